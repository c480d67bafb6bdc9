"""Numerical parity of ctrlc_core.model with the official CTRL-C implementation.

Uses shared/fixtures/official_ctrlc (skipped when absent): weights, inputs, outputs and
head-averaged attention of the official model at a tiny size, and the official state-dict keys
of the paper configuration.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch

from ctrlc_core.model.configs import get_config
from ctrlc_core.model.ctrlc import CTRLC, HEAD_KEYS
from ctrlc_core.model.official import load_official_state_dict

TOL = 1e-5


@pytest.fixture(scope="module")
def tiny_npz(official_fixture_dir):
    with np.load(official_fixture_dir / "ctrlc_official_tiny.npz") as z:
        return {k: z[k] for k in z.files}


@pytest.fixture(scope="module")
def tiny_model(tiny_npz):
    torch.manual_seed(0)
    model = CTRLC("official-tiny")
    state = {k[len("state/"):]: torch.from_numpy(v) for k, v in tiny_npz.items() if k.startswith("state/")}
    assert all(v.dtype == torch.float16 for v in state.values() if v.is_floating_point())
    load_official_state_dict(model, state)  # float16 -> float32, strict
    return model.eval()


def _inputs(z):
    return (torch.from_numpy(z["input/image"]), torch.from_numpy(z["input/lines"]),
            torch.from_numpy(z["input/line_mask"]))


def _max_err(a, b) -> float:
    return float(np.abs(np.asarray(a, dtype=np.float64) - np.asarray(b, dtype=np.float64)).max())


@pytest.fixture(scope="module")
def outputs(tiny_model, tiny_npz):
    with torch.no_grad():
        explicit = tiny_model(*_inputs(tiny_npz), return_attention=True)
        fast = tiny_model(*_inputs(tiny_npz))
    return explicit, fast


def test_fixture_shapes(tiny_npz):
    assert tiny_npz["input/image"].shape == (2, 3, 128, 160)
    assert tiny_npz["input/lines"].shape == (2, 24, 3)
    assert tiny_npz["attention/enc_attns"].shape == (2, 2, 4, 5, 4, 5)
    assert tiny_npz["attention/dec_self_attns"].shape == (2, 2, 27, 27)
    assert tiny_npz["attention/dec_cross_attns"].shape == (2, 2, 27, 4, 5)


@pytest.mark.parametrize("path", ["explicit", "fast"])
def test_outputs_match_official(outputs, tiny_npz, path):
    out = outputs[0] if path == "explicit" else outputs[1]
    off = out.official_outputs()
    assert len(off["aux_outputs"]) == 1
    for k in HEAD_KEYS:
        name = f"pred_{k}"
        assert off[name].shape == tiny_npz[f"output/{name}"].shape
        assert _max_err(off[name], tiny_npz[f"output/{name}"]) <= TOL, name
        assert _max_err(off["aux_outputs"][0][name], tiny_npz[f"output/aux0/{name}"]) <= TOL, name
        # per-layer stacks: layer 0 = aux0, layer -1 = final
        assert _max_err(out.layers[k][0], tiny_npz[f"output/aux0/{name}"]) <= TOL
        assert torch.equal(out.layers[k][-1], getattr(out, k))


def test_attention_matches_official(outputs, tiny_npz):
    out = outputs[0]
    heads = get_config("official-tiny").nheads  # layer first (2 layers), then batch (2 images)
    assert out.attention["enc_self"].shape == (2, 2, heads, 4, 5, 4, 5)
    assert out.attention["dec_self"].shape == (2, 2, heads, 27, 27)
    assert out.attention["dec_cross"].shape == (2, 2, heads, 27, 4, 5)
    for k, v in out.official_attention().items():
        assert v.shape == tiny_npz[f"attention/{k}"].shape, k
        assert _max_err(v, tiny_npz[f"attention/{k}"]) <= TOL, k
    # padded lines (sample 1, lines 16..23 -> tokens 19..26) receive no attention
    assert out.attention["dec_self"][:, 1, :, :, 19:].abs().max() == 0


def test_fast_path_equals_explicit_path(outputs):
    explicit, fast = outputs
    assert fast.attention is None
    for k in HEAD_KEYS:
        assert _max_err(getattr(fast, k), getattr(explicit, k)) <= TOL
        assert _max_err(fast.layers[k], explicit.layers[k]) <= TOL


def test_position_embedding_is_normalized_as_official(tiny_model, tiny_npz):
    # The official build_position_encoding hard-codes normalize=True; the fixture agrees.
    assert tiny_model.backbone[1].normalize
    other = CTRLC(get_config("official-tiny", pos_normalize=False)).eval()
    other.load_state_dict(tiny_model.state_dict())
    with torch.no_grad():
        zvp = other(*_inputs(tiny_npz)).zvp
    assert _max_err(zvp, tiny_npz["output/pred_zvp"]) > 1e-3


def test_paper_state_dict_equals_official_keys(official_fixture_dir):
    rows = [line.rstrip("\n").split("\t")
            for line in (official_fixture_dir / "official_state_dict_keys.tsv").read_text().splitlines()]
    assert len(rows) == 462
    with torch.device("meta"):
        model = CTRLC("paper")
    ours = [(k, "x".join(map(str, v.shape)), str(v.dtype)) for k, v in model.state_dict().items()]
    assert ours == [tuple(r) for r in rows]  # same keys, same order, same shapes and dtypes
    # parameter counts from the fixture README
    params = list(model.parameters())
    assert sum(p.numel() for p in params) == 41_347_785
    assert sum(p.numel() for p in params if p.requires_grad) == 41_125_385
    assert sum(v.numel() for v in model.state_dict().values()) == 41_454_025
