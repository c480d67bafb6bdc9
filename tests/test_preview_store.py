"""The validation previews on disk (ctrlc_core.train.previews): what the hooks were given is what
load_evals reads back, and replay() repeats the engine's hook calls from the run folder."""

from __future__ import annotations

import json

import numpy as np
import pytest

from ctrlc_core import metrics as M
from ctrlc_core.train import previews as PS
from ctrlc_core import train as T
from test_train import Recorder, tiny


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    out = tmp_path_factory.mktemp("previews") / "run"
    rec = Recorder()
    T.train(tiny(out, "epochs=1", "checkpoint_every=0", "preview_every=2", "val_size=3"), hooks=[rec], echo=None)
    return out, rec


def _same_sample(a, b):
    assert a.sample_id == b.sample_id and (a.width, a.height) == (b.width, b.height)
    assert np.array_equal(a.image, b.image)
    assert (a.camera is None) == (b.camera is None)
    if a.camera is not None:
        assert np.allclose([a.camera.pitch, a.camera.roll, a.camera.vfov], [b.camera.pitch, b.camera.roll, b.camera.vfov], atol=0)
    for k in PS.LAYER_KEYS:
        assert np.array_equal(np.asarray(a.layers[k], np.float32), b.layers[k]), k
    assert np.allclose(a.zenith_vp, b.zenith_vp) and np.allclose(a.horizon, b.horizon)
    assert np.array_equal(a.segments_px, b.segments_px) and np.array_equal(a.line_mask, b.line_mask)
    assert np.array_equal(a.vline_labels, b.vline_labels) and np.array_equal(a.hline_labels, b.hline_labels)
    assert np.allclose(a.calibration.horizon_px, b.calibration.horizon_px)
    assert a.calibration.pitch_deg == pytest.approx(b.calibration.pitch_deg)


def test_every_evaluation_round_trips(run):
    out, rec = run
    loaded = PS.load_evals(out)
    assert [(e.step, e.full) for e in loaded] == [(e.step, e.full) for e in rec.evals] == [(0, True), (2, False), (4, False), (4, True)]
    for got, given in zip(loaded, rec.evals):
        assert got.epoch == given.epoch and len(got.samples) == len(given.samples) == 3
        assert got.metrics["horizon_auc"] == pytest.approx(given.metrics["horizon_auc"])
        for a, b in zip(given.samples, got.samples):
            _same_sample(a, b)
    assert sorted(p.name for p in (out / "previews").iterdir()) == [
        "samples.npz", "step_000000000_full.npz", "step_000000002_preview.npz", "step_000000004_full.npz",
        "step_000000004_preview.npz"]


def test_replay_repeats_the_hook_calls_in_order(run):
    out, rec = run
    calls = PS.replay(out)
    expected = [("on_eval", 0)] + [x for s in (1, 2, 3, 4) for x in [("on_step", s)] + ([("on_eval", s)] if s in (2, 4) else [])]
    expected.append(("on_eval", 4))
    assert [(n, p.step) for n, p in calls] == expected
    steps = [p for n, p in calls if n == "on_step"]
    for a, b in zip(steps, rec.steps):
        assert (a.step, a.epoch, a.steps_per_epoch) == (b.step, b.epoch, b.steps_per_epoch)
        assert a.loss == pytest.approx(b.loss) and a.terms == pytest.approx(b.terms) and a.lr == pytest.approx(b.lr)


def test_sample_errors_against_an_independent_computation(run):
    _, rec = run
    s = rec.evals[-1].samples[0]
    e = PS.sample_errors(s)
    cal, g = s.calibration, s.camera
    up = np.degrees(np.arccos(np.clip(np.dot(cal.up / np.linalg.norm(cal.up), g.up / np.linalg.norm(g.up)), -1, 1)))
    assert e["up_error_deg"] == pytest.approx(up, abs=1e-6)
    assert e["fov_error_deg"] == pytest.approx(abs(cal.vfov_deg - np.degrees(g.vfov)))
    # the horizon error: vertical distances at the two borders, over the height
    ends_p, ends_g = np.asarray(cal.horizon_px), M.camera.horizon_border_points_px(s.horizon, s.width, s.height)
    assert e["horizon_error"] == pytest.approx(np.abs(ends_p[:, 1] - ends_g[:, 1]).max() / s.height)


def test_a_run_without_stored_previews_replays_its_log(tmp_path):
    (tmp_path / "log.jsonl").write_text("\n".join(json.dumps(r) for r in [
        {"kind": "start", "steps_per_epoch": 5, "world_size": 1},
        {"kind": "eval", "step": 0, "epoch": 0, "val/horizon_auc": 0.25},
        {"kind": "train", "step": 1, "epoch": 0, "step_in_epoch": 1, "loss": 2.0, "loss_zvp": 0.5, "lr": 1e-4,
         "lr_backbone": 1e-5, "images_per_s": 3.0, "data_wait": 0.1}]) + "\n{torn")
    calls = PS.replay(tmp_path)
    assert [(n, p.step) for n, p in calls] == [("on_eval", 0), ("on_step", 1)]
    assert calls[0][1].metrics == {"horizon_auc": 0.25} and calls[0][1].samples == []
    assert calls[1][1].terms == {"loss_zvp": 0.5} and calls[1][1].lr == {"lr": 1e-4, "lr_backbone": 1e-5}
    with pytest.raises(FileNotFoundError):
        PS.replay(tmp_path / "nothing")
