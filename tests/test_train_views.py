"""The live views of ``ctrlc train`` (ctrlc_viz.rerun_train, ctrlc_viz.viser_train, apps.train_views):
what the recording and the scene hold equals what the engine gave the hooks, training never
depends on a viewer, and a finished run replays from its folder."""

from __future__ import annotations

import numpy as np
import pytest
import rrd

from apps import cli
from ctrlc_core import train as T
from ctrlc_core.train.previews import sample_errors
from test_train import TINY, Recorder

FAST = [s for s in TINY if not s.startswith(("epochs=", "checkpoint_every=", "preview_every=", "val_size="))] + [
    "epochs=1", "checkpoint_every=0", "preview_every=2", "val_size=3"]


def _cli_train(monkeypatch, out, *flags):
    """``ctrlc train`` in this process, with a Recorder beside the views; -> (exit code,
    recorder, the views' hooks as the engine got them)."""
    rec, seen = Recorder(), {}
    real = T.train

    def train(cfg, hooks=(), **kw):
        seen["hooks"] = list(hooks)
        result = real(cfg, hooks=[*hooks, rec], **kw)
        seen["after"] = [h.wait_idle(60) for h in hooks]
        if "inspect" in seen:
            seen["inspect"](hooks)
        return result

    monkeypatch.setattr(T, "train", train)
    return rec, seen, lambda: cli.main(["train", "--out", str(out), *flags, *[f"--set={s}" for s in FAST]])


def border_ys(line, width, height):
    """y pixel of a normalized line (a, b, c) at x = 0 and x = W (s = 2 / min(W, H), centre origin)."""
    a, b, c = np.asarray(line, np.float64)
    s = 2.0 / min(width, height)
    ys = []
    for x_px in (0.0, float(width)):
        x_n = (x_px - width / 2) * s
        ys.append(-(a * x_n + c) / b / s + height / 2)
    return np.array(ys)


@pytest.fixture(scope="module")
def rerun_run(tmp_path_factory):
    mp = pytest.MonkeyPatch()
    tmp = tmp_path_factory.mktemp("rerun_view")
    rec, seen, run = _cli_train(mp, tmp / "run", "--rerun", "--save", str(tmp / "live.rrd"))
    try:
        code = run()
    finally:
        mp.undo()
    return code, rec, seen, rrd.read_rows(tmp / "live.rrd"), tmp


def test_rerun_scalars_and_step_timeline_equal_the_hook_data(rerun_run):
    code, rec, seen, rows, _ = rerun_run
    assert code == 0 and seen["after"] == [True] and seen["hooks"][0].dropped == 0
    steps = [s.step for s in rec.steps]
    assert steps == [1, 2, 3, 4]
    total = {r.times["step"]: r.data["Scalars:scalars"][0] for r in rows if r.entity == "/train/loss/total" and not r.static}
    assert total == pytest.approx({s.step: s.loss for s in rec.steps})
    for s in rec.steps:
        assert rrd.logged_at(rows, "/train/loss/loss_zvp", "Scalars:scalars", "step", s.step) == pytest.approx([s.terms["loss_zvp"]])
        assert rrd.logged_at(rows, "/train/layers/loss_hl/layer_0", "Scalars:scalars", "step", s.step) == \
            pytest.approx([s.terms["loss_hl_0"]])
        assert rrd.logged_at(rows, "/train/layers/loss_hl/layer_1", "Scalars:scalars", "step", s.step) == \
            pytest.approx([s.terms["loss_hl"]])
        assert rrd.logged_at(rows, "/train/lr/lr", "Scalars:scalars", "step", s.step) == pytest.approx([s.lr["lr"]])
    train_rows = [r for r in rows if r.entity.startswith("/train/") and not r.static]
    assert {r.times["step"] for r in train_rows} == set(steps) and all("epoch" not in r.times for r in train_rows)
    # evaluation metrics: full passes on the epoch timeline
    full = [e for e in rec.evals if e.full]
    assert [(e.step, e.epoch) for e in full] == [(0, 0), (4, 1)]
    for e in full:
        assert rrd.logged_at(rows, "/val/metrics/rate/horizon_auc", "Scalars:scalars", "epoch", e.epoch) == \
            pytest.approx([e.metrics["horizon_auc"]])
        assert rrd.logged_at(rows, "/val/metrics/median_deg/up_error_deg_median", "Scalars:scalars", "epoch", e.epoch) == \
            pytest.approx([e.metrics["up_error_deg_median"]])
        assert rrd.logged_at(rows, "/val/metrics/layers/horizon_auc/layer_0", "Scalars:scalars", "epoch", e.epoch) == \
            pytest.approx([e.metrics["layer0/horizon_auc"]])
    # one unit per plot: every validation series sits in its unit's group
    groups = {"median_deg": "_deg_median", "mean_deg": "_deg_mean", "rate": ("horizon_auc", "_accuracy"), "loss": "loss",
              "horizon_error": "horizon_error"}
    val = {r.entity for r in rows if r.entity.startswith("/val/metrics/")}
    assert len(val) == len([k for k in full[0].metrics if k != "n"])
    for entity in val:
        group, name = entity.split("/")[3], entity.split("/")[-1]
        if group == "layers":
            continue
        want = groups[group]
        assert (name.endswith(want) if group.endswith("_deg") else name.startswith(want) if group in ("loss", "horizon_error")
                else name == want[0] or name.endswith(want[1])), entity
    # no legend over the curves: each series has its own colour, named in the legend panel
    loss_colours = {r.entity: r.data["SeriesLines:colors"][0] for r in rows if r.static and r.entity.startswith("/train/loss/")}
    assert len(set(loss_colours.values())) == len(loss_colours) >= 6
    legend = rrd.static(rows, "/train/legend", "TextDocument:text")[0]
    assert "loss (final layer): total black, zvp blue" in legend


def test_rerun_validation_images_show_the_hook_horizons(rerun_run):
    _, rec, _, rows, _ = rerun_run
    for e in rec.evals:
        if not e.full or e.step == 0:  # step 4: the preview and the full pass agree (same weights)
            for k, p in enumerate(e.samples):
                base = f"/val/samples/{k}"
                pred = rrd.logged_at(rows, f"{base}/horizon/pred", "LineStrips2D:strips", "step", e.step)[0]
                assert np.array(pred)[:, 0] == pytest.approx([0, p.width])
                assert np.array(pred)[:, 1] == pytest.approx(border_ys(p.layers["hl"][-1], p.width, p.height), abs=1e-3)
                gt = rrd.logged_at(rows, f"{base}/horizon/gt", "LineStrips2D:strips", "step", e.step)[0]
                assert np.array(gt)[:, 1] == pytest.approx(border_ys(p.horizon, p.width, p.height), abs=1e-3)
                ids = rrd.logged_at(rows, f"{base}/segments", "LineStrips2D:class_ids", "step", e.step)
                v = np.asarray(p.layers["vline"][-1])[p.line_mask] > 0.5
                h = np.asarray(p.layers["hline"][-1])[p.line_mask] > 0.5
                assert list(ids) == list(np.where(v, 1, np.where(h, 2, 5)))  # vertical, horizontal, neither
        if e.samples:  # the errors in a table, the tiles' labels short
            table = rrd.logged_at(rows, "/val/sample_errors", "TextDocument:text", "step", e.step)[0]
            for k, p in enumerate(e.samples):
                errs = sample_errors(p)
                assert f"| {k} | {errs['horizon_error']:.3f} | {errs['up_error_deg']:.1f} |" in table
                assert rrd.logged_at(rows, f"/val/samples/{k}/horizon/pred", "LineStrips2D:labels", "step", e.step) == ["pred"]
    for k in range(3):  # each image once, static, at the original size
        assert rrd.static(rows, f"/val/samples/{k}", "EncodedImage:blob") is not None
    assert sum(1 for r in rows if r.entity == "/val/samples/0" and "EncodedImage:blob" in r.data) == 1


def test_replay_rebuilds_the_same_recording(rerun_run, monkeypatch):
    _, rec, _, rows, tmp = rerun_run
    assert cli.main(["train", "--replay", str(tmp / "run"), "--rerun", "--save", str(tmp / "replay.rrd")]) == 0
    again = rrd.read_rows(tmp / "replay.rrd")
    for entity in ("/train/loss/total", "/train/layers/loss_zvp/layer_0", "/train/lr/lr_backbone"):
        a = [(r.times["step"], r.data["Scalars:scalars"]) for r in rows if r.entity == entity and not r.static]
        b = [(r.times["step"], r.data["Scalars:scalars"]) for r in again if r.entity == entity and not r.static]
        assert a == b and len(a) == 4
    for step in (0, 2, 4):
        for k in range(3):
            path = f"/val/samples/{k}/horizon/pred"
            assert np.array(rrd.logged_at(again, path, "LineStrips2D:strips", "step", step)) == \
                pytest.approx(np.array(rrd.logged_at(rows, path, "LineStrips2D:strips", "step", step)))
    assert rrd.logged_at(again, "/val/metrics/rate/horizon_auc", "Scalars:scalars", "epoch", 1) == \
        pytest.approx(rrd.logged_at(rows, "/val/metrics/rate/horizon_auc", "Scalars:scalars", "epoch", 1))


def test_replay_bad_input_is_one_line(tmp_path, capsys):
    assert cli.main(["train", "--replay", str(tmp_path), "--rerun"]) == 2
    assert cli.main(["train", "--replay", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 2 and "no log.jsonl" in err[0] and "needs --rerun" in err[1]


def _rotation(wxyz):
    w, x, y, z = np.asarray(wxyz, np.float64) / np.linalg.norm(wxyz)
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                     [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                     [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])


def test_viser_scene_holds_the_predictions_and_training_needs_no_client(tmp_path, monkeypatch):
    from ctrlc_viz.rerun_sinks import free_port

    port = free_port(0)
    found = {}

    def inspect(hooks):
        (view,) = hooks
        found["url"], found["clients"], found["step"] = view.url, view.num_clients(), view.step
        last = rec.evals[-1]
        found["scenes"] = len(view.scenes)
        for scene, p in zip(view.scenes, last.samples):
            # the camera-to-world rotation takes the camera's own up vector to world up (+y)
            pred = _rotation(scene.nodes["prediction"].frame.wxyz)
            assert pred @ p.calibration.up == pytest.approx([0, 1, 0], abs=1e-5)
            gt = _rotation(scene.nodes["gt"].frame.wxyz)
            assert gt @ p.camera.up == pytest.approx([0, 1, 0], abs=1e-5)
            assert scene.nodes["prediction"].frustum.fov == pytest.approx(np.radians(p.calibration.vfov_deg))
        errors = view.errors.content
        from ctrlc_core.train.previews import sample_errors

        for k, p in enumerate(last.samples):
            e = sample_errors(p)
            assert f"| {k} | {e['horizon_error']:.3f} | {e['up_error_deg']:.2f}° | {e['pitch_error_deg']:.2f}°" in errors
        view.select(2)
        found["caption"] = view.caption.content
        found["image"] = np.asarray(view.image.image.image).shape
        # the slider goes back to the first evaluation: its predictions are drawn
        assert view.history.max == len(rec.evals) - 1 and view.shown() is not None and view.shown().step == 4
        view.history.value = 0
        first = rec.evals[0]
        assert view.shown().step == 0 and not view.follow.value
        for scene, p in zip(view.scenes, first.samples):
            assert _rotation(scene.nodes["prediction"].frame.wxyz) @ p.calibration.up == pytest.approx([0, 1, 0], abs=1e-5)

    rec, seen, run = _cli_train(monkeypatch, tmp_path / "run", "--viser", "--port", str(port))
    seen["inspect"] = inspect
    assert run() == 0
    assert found["url"] == f"http://127.0.0.1:{port}/" and found["clients"] == 0 and found["step"] == 4
    assert found["scenes"] == 3 and rec.evals[-1].samples[2].sample_id in found["caption"]
    assert found["image"][:2] == (72, 96)


def test_a_broken_or_closed_view_never_stops_training(tmp_path, monkeypatch, capsys):
    from ctrlc_viz import rerun_train
    from ctrlc_viz.viser_train import ViserTrainView

    def boom(info):
        raise RuntimeError("viewer gone")

    monkeypatch.setattr(rerun_train, "log_step", boom)
    view = rerun_train.RerunTrainView()
    viser_view = ViserTrainView(port=0)

    class CloseMidRun:
        def on_step(self, info):
            if info.step == 2:
                viser_view.close()

    result = T.train(T.apply_overrides(T.RECIPES["cpu-small"], FAST + [f"out={tmp_path / 'run'}"]),
                     hooks=[view, viser_view, CloseMidRun()], echo=None)
    assert result.status == "done" and result.step == 4
    view.close()
    assert isinstance(view.queue.error, RuntimeError) and not view.queue.enabled
    err = capsys.readouterr().err
    assert err.count("rerun view: disabled after an error in the viewer thread: RuntimeError: viewer gone") == 1
    assert not viser_view.queue.enabled


def test_validation_metrics_group_by_unit_and_unknown_ones_stay_out_of_the_plots():
    from ctrlc_viz import rerun_paths as P

    assert P.val_metric_path("up_error_deg_median") == "val/metrics/median_deg/up_error_deg_median"
    assert P.val_metric_path("fov_error_deg_mean") == "val/metrics/mean_deg/fov_error_deg_mean"
    assert P.val_metric_path("hline_accuracy") == "val/metrics/rate/hline_accuracy"
    assert P.val_metric_path("horizon_error_median") == "val/metrics/horizon_error/horizon_error_median"
    assert P.val_metric_path("loss_zvp") == "val/metrics/loss/loss_zvp"
    assert P.val_metric_path("layer2/horizon_auc") == "val/metrics/layers/horizon_auc/layer_2"
    assert P.val_metric_path("something_new") == "val/metrics/other/something_new"
    assert P.val_metric_path("no_lines_horizon_auc") == "val/metrics/rate/no_lines_horizon_auc"
    assert P.val_metric_path("no_lines_up_error_deg_median") == "val/metrics/other/no_lines_up_error_deg_median"


def test_the_consistency_term_gets_its_per_layer_plot_when_the_run_weights_it(tmp_path):
    from apps.train_views import _uses_consistency
    from ctrlc_viz import blueprints

    def origins(bp):
        def walk(c):
            if hasattr(c, "origin"):
                yield str(c.origin)
            else:
                for x in c.contents:
                    yield from walk(x)
        return set(walk(bp.root_container))

    with_it = origins(blueprints.training_blueprint(2, terms=blueprints.PAPER_TERMS + ("loss_consistency",)))
    assert "train/layers/loss_consistency" in with_it and "train/layers/loss_zvp" in with_it
    assert "train/layers/loss_consistency" not in origins(blueprints.training_blueprint(2))
    (tmp_path / "config.json").write_text('{"config": {"loss_consistency": 0.5}}')
    assert _uses_consistency(tmp_path)
    (tmp_path / "config.json").write_text('{"config": {"loss_consistency": 0.0}}')
    assert not _uses_consistency(tmp_path) and not _uses_consistency(tmp_path / "missing")
