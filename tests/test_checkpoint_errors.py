"""A checkpoint that fails to load is ONE complete line naming the file and the reason (torch's
own messages run to several lines and sentences: the sentence naming the cause is kept whole)."""

from __future__ import annotations

import re

import numpy as np
import pytest
import torch

from ctrlc_core.model import CTRLC
from ctrlc_core.model import checkpoint as CK


class NotWeights:
    """Pickled by torch.save as a code reference: weights_only=True refuses it."""


def _tiny_checkpoint(path):
    torch.manual_seed(0)
    CK.save_checkpoint(CTRLC("official-tiny").eval(), path)
    return path


def _garbage(p):
    p.write_bytes(np.random.default_rng(0).integers(0, 256, 4096, dtype=np.uint8).tobytes())


def _truncated(p):
    data = _tiny_checkpoint(p.with_name("whole.pth")).read_bytes()
    p.write_bytes(data[: len(data) // 2])


def _truncated_legacy(p):
    whole = p.with_name("legacy.pth")
    torch.save({"model": {"w": torch.zeros(64)}}, whole, _use_new_zipfile_serialization=False)
    data = whole.read_bytes()
    p.write_bytes(data[:-8])  # inside the tensor data: torch says "unexpected EOF"


CASES = {
    "garbage": (_garbage, "neither a zip archive nor a pickle; torch says: Unsupported operand"),
    "text": (lambda p: p.write_text("definitely not a checkpoint\n"), "neither a zip archive nor a pickle"),
    "empty": (lambda p: p.write_bytes(b""), "the file is empty"),
    "truncated": (_truncated, "a damaged or truncated zip archive; torch says: PytorchStreamReader failed reading zip archive"),
    "truncated legacy": (_truncated_legacy, "a truncated pickle"),
    "python objects": (lambda p: torch.save({"model": NotWeights()}, p), "Python objects besides weights"),
    "no model": (lambda p: torch.save({"optimizer": {"lr": 0.1}, "step": 3}, p),
                 "without model weights (expected a state dict or a 'model' entry, found only optimizer, step)"),
    "empty model": (lambda p: torch.save({"model": {}, "step": 3}, p), "found an empty 'model' entry"),
    "empty dict": (lambda p: torch.save({}, p), "found an empty dict"),
    "a tensor": (lambda p: torch.save(torch.zeros(3), p), "not a checkpoint (a Tensor, expected a dict)"),
}


def _check_one_complete_line(msg: str, path) -> None:
    assert "\n" not in msg and "\x1b" not in msg, msg
    assert msg.startswith(f"{path}: "), msg
    assert msg.endswith(")") and msg.count("(") == msg.count(")"), msg  # the reason is closed, not cut off
    assert "..." not in msg and len(msg) < 400, msg


@pytest.mark.parametrize("case", list(CASES))
def test_a_bad_checkpoint_is_one_complete_line(tmp_path, case):
    make, reason = CASES[case]
    path = tmp_path / "bad checkpoint.pth"
    make(path)
    with pytest.raises(CK.CheckpointLoadError) as info:
        CK.load_model(path)
    msg = str(info.value)
    _check_one_complete_line(msg, path)
    assert reason in msg, msg
    assert isinstance(info.value, ValueError)  # the interface callers catch


@pytest.mark.parametrize("case", ["garbage", "truncated", "python objects"])
def test_torch_s_reason_is_quoted_whole(tmp_path, case):
    """The part after "torch says:" is a whole sentence of torch's message (kept in ``detail``):
    it ends where torch's sentence ends, never mid-word."""
    CASES[case][0](tmp_path / "x.pth")
    with pytest.raises(CK.CheckpointLoadError) as info:
        CK.load_model(tmp_path / "x.pth")
    said = str(info.value).split("torch says: ", 1)[1][:-1]
    full = " ".join(info.value.detail.split())
    at = full.find(said)
    assert at >= 0, (said, full)
    after = full[at + len(said):at + len(said) + 1]
    assert after in ("", ".", " "), (said, full)
    assert "weights_only" not in said and "Re-running" not in said  # torch's advice is left out


def test_a_missing_checkpoint_names_the_file(tmp_path):
    with pytest.raises(CK.CheckpointLoadError, match=re.escape(f"{tmp_path / 'none.pth'}: checkpoint not found")):
        CK.load_model(tmp_path / "none.pth")


def test_the_apps_print_it_as_one_line_with_exit_2(tmp_path, capsys):
    from apps import attention_inspector, cli

    bad = tmp_path / "garbage.pth"
    _garbage(bad)
    assert attention_inspector.main(["--checkpoint", str(bad), "--save", str(tmp_path / "x.rrd")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith(f"error: {bad}: not a readable PyTorch checkpoint (") and len(err.splitlines()) == 1, err
    assert not (tmp_path / "x.rrd").exists()
    import cv2

    image = tmp_path / "image.png"
    cv2.imwrite(str(image), np.full((64, 64, 3), 128, np.uint8))
    assert cli.main(["calibrate", str(image), "--checkpoint", str(bad), "--no-progress"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and str(bad) in err and re.search(r"Unsupported operand \d+\)$", err), err
