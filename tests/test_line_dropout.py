"""Line-token dropout (``TrainConfig.line_dropout``, ``data.sources.drop_lines``): a dropped
training sample has no valid line token and no line label but keeps its image and targets, the
share dropped follows the probability, reproducibly, the other samples are untouched, and a
batch without lines still trains the image pathway and the heads."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from ctrlc_core import labels as LB
from ctrlc_core import train as T
from ctrlc_core.data.dataset import DatasetOptions, collate
from ctrlc_core.data.sources import MixedDataset, SourceOptions, SyntheticSource
from ctrlc_core.losses import CTRLCCriterion
from ctrlc_core.model import build_model, get_config

OPTIONS = DatasetOptions(input_size=(64, 64), num_lines=32)
KEYS = 16


@pytest.fixture(scope="module")
def source():
    return SyntheticSource(SourceOptions(synthetic_size=(160, 120)))


def _dataset(source, p):
    return MixedDataset([source], [1.0], KEYS, OPTIONS, seed=3, line_dropout=p)


def _dropped(sample) -> bool:
    return not bool(sample["line_mask"].any())


def test_a_dropped_sample_has_no_lines_and_keeps_its_image_and_targets(source):
    plain, dropped = _dataset(source, 0.0), _dataset(source, 1.0)
    for i in range(2):
        a, b = plain[(0, i)], dropped[(0, i)]
        assert a["line_mask"].sum() > 5 and (a["vline_labels"] != LB.IGNORE).any()
        assert _dropped(b) and not b["lines"].any() and not b["segs"].any()
        assert (b["vline_labels"] == LB.IGNORE).all() and (b["hline_labels"] == LB.IGNORE).all()
        assert torch.equal(a["image"], b["image"]) and a["sample_id"] == b["sample_id"]
        for key in ("zvp", "hl", "fovy", "hvps"):
            assert torch.equal(a[key], b[key]), key


def test_the_share_dropped_follows_the_probability_and_the_rest_is_untouched(source):
    plain, half, again = _dataset(source, 0.0), _dataset(source, 0.5), _dataset(source, 0.5)
    flags = []
    for i in range(KEYS):
        a, b = plain[(0, i)], half[(0, i)]
        flags.append(_dropped(b))
        assert _dropped(again[(0, i)]) == flags[-1]  # reproducible per key
        if not flags[-1]:
            for key in ("lines", "line_mask", "vline_labels", "hline_labels"):
                assert torch.equal(a[key], b[key]), key
    assert 3 <= sum(flags) <= KEYS - 3, flags  # Binomial(16, 0.5): outside this 0.4% of seeds
    other_epoch = [_dropped(half[(1, i)]) for i in range(KEYS)]
    assert other_epoch != flags  # a fresh draw each epoch


def test_a_batch_without_lines_trains_the_image_pathway_and_the_heads(source):
    batch = collate([_dataset(source, 1.0)[(0, i)] for i in range(2)])
    torch.manual_seed(0)
    model = build_model(dataclasses.replace(get_config("official-tiny"), input_size=(64, 64), max_lines=32)).train()
    loss, parts = CTRLCCriterion()(model(batch["image"], batch["lines"], batch["line_mask"]), batch)
    assert torch.isfinite(loss)
    value = {k: float(v.detach()) for k, v in parts.items()}
    assert value["loss_vline_ce"] == 0.0 and value["loss_hline_ce"] == 0.0
    assert value["loss_zvp"] > 0 and value["loss_fovy"] > 0
    loss.backward()
    for name in ("input_proj.weight", "zvp_embed.weight"):
        grad = dict(model.named_parameters())[name].grad
        assert grad is not None and torch.isfinite(grad).all() and grad.abs().sum() > 0, name


def test_the_run_config_passes_it_to_the_training_data_and_checks_its_range(tmp_path):
    cfg = T.apply_overrides(T.RECIPES["cpu-small"], ["model=official-tiny", "input_size=64x64", "num_lines=32",
                                                     "synthetic_size=96x72", "batch_size=2", "epoch_size=4",
                                                     "num_workers=0", "line_dropout=0.25", f"out={tmp_path}"])
    assert T.build_data(cfg).dataset.line_dropout == 0.25
    assert T.build_data(dataclasses.replace(cfg, line_dropout=0.0)).dataset.line_dropout == 0.0
    with pytest.raises(T.TrainError, match="line_dropout"):
        T.validate(dataclasses.replace(cfg, line_dropout=1.5))


def test_validation_of_a_line_dropout_run_reports_what_the_image_alone_gives(source):
    from ctrlc_core.data.sources import drop_lines
    from ctrlc_core.train.validation import ValSet, validate_model

    cfg = T.apply_overrides(T.RECIPES["cpu-small"], ["model=official-tiny", "input_size=64x64", "num_lines=32",
                                                     "batch_size=2", "line_dropout=0.5"])
    records = source.val_records(4)
    samples = []
    for k, rec in enumerate(records):
        s = _dataset(source, 0.0).data.load_record(rec, np.random.default_rng([0, 99, k]), k)
        samples.append({**s, "sample_id": rec.name})
    torch.manual_seed(0)
    model = build_model(cfg.model_config())
    criterion = CTRLCCriterion()
    metrics, _ = validate_model(model, ValSet(records, samples), cfg, torch.device("cpu"), criterion)
    # the same samples with their lines dropped, through the plain pass of a run without dropout
    plain_cfg = dataclasses.replace(cfg, line_dropout=0.0)
    blind, _ = validate_model(model, ValSet(records, [drop_lines(dict(s)) for s in samples]), plain_cfg,
                              torch.device("cpu"), criterion)
    assert not any(k.startswith("no_lines_") for k in blind)
    assert metrics["no_lines_horizon_auc"] == pytest.approx(blind["horizon_auc"], abs=1e-9)
    for key in ("up", "fov"):
        assert metrics[f"no_lines_{key}_error_deg_median"] == pytest.approx(blind[f"{key}_error_deg_median"], abs=1e-6)
    assert metrics["up_error_deg_median"] != pytest.approx(blind["up_error_deg_median"], abs=1e-6)  # the lines count
    from ctrlc_core.report import validation_line

    assert f"without lines: horizon AUC {metrics['no_lines_horizon_auc'] * 100:.1f}%" in validation_line(metrics)
    assert "without lines" not in validation_line(blind)


def test_a_dropped_sample_leaves_the_line_losses_of_the_others_as_they_were(source):
    plain, dropped = _dataset(source, 0.0), _dataset(source, 1.0)
    torch.manual_seed(0)
    model = build_model(dataclasses.replace(get_config("official-tiny"), input_size=(64, 64), max_lines=32)).eval()
    criterion = CTRLCCriterion()

    def terms(samples):
        batch = collate(samples)
        with torch.no_grad():
            return criterion(model(batch["image"], batch["lines"], batch["line_mask"]), batch)[1]

    alone, mixed = terms([plain[(0, 0)]]), terms([plain[(0, 0)], dropped[(0, 1)]])
    for key in ("loss_vline_ce", "loss_hline_ce"):
        assert float(alone[key]) > 0
        assert float(mixed[key]) == pytest.approx(float(alone[key]), rel=1e-5), key
    assert float(mixed["loss_zvp"]) != pytest.approx(float(alone["loss_zvp"]), rel=1e-5)  # the image-only sample counts there
