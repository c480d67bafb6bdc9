"""Evaluation runner: known predictions give known errors; only existing ground truth is scored."""

from types import SimpleNamespace

import numpy as np
import pytest

from ctrlc_core.data.records import record_from_camera
from ctrlc_core import camera
from ctrlc_core import evaluate as E
from ctrlc_core import metrics as M
from ctrlc_core import report


def prediction(geo: camera.CameraGeometry, **kw):
    fields = dict(zenith_vp=geo.zenith_vp, horizon=geo.horizon, vfov=geo.vfov, pitch=geo.pitch, roll=geo.roll, status="ok")
    fields.update(kw)
    return SimpleNamespace(**fields)


def test_exact_prediction_has_zero_errors_and_perturbations_show_up():
    geo = camera.CameraGeometry.from_degrees(640, 480, 10.0, -5.0, 60.0)
    rec = record_from_camera("a", geo)
    errs = E.image_errors(prediction(geo), rec)
    for k in E.ERROR_KEYS:
        assert errs[k] == pytest.approx(0.0, abs=1e-6), k
    off = camera.CameraGeometry.from_degrees(640, 480, 12.0, -5.0, 66.0)
    errs = E.image_errors(prediction(off), rec)
    assert errs["pitch_error_deg"] == pytest.approx(2.0) and errs["roll_error_deg"] == pytest.approx(0.0, abs=1e-9)
    assert errs["fov_error_deg"] == pytest.approx(6.0)
    assert errs["up_error_deg"] == pytest.approx(2.0)
    # the zenith VP back-projected with the TRUE focal: not 2° (the VP moved with the focal too)
    assert errs["zenith_error_deg"] > 0 and errs["zenith_error_deg"] != pytest.approx(2.0)
    assert errs["horizon_error"] > 0


def test_missing_fields_give_nan_and_summary_uses_what_exists():
    geo = camera.CameraGeometry.from_degrees(640, 480, 0.0, 3.0, 50.0)
    recs = [record_from_camera("a", geo), record_from_camera("b", geo)]
    preds = [prediction(geo), SimpleNamespace(horizon=geo.horizon, zenith_vp=None, vfov=None, pitch=None, roll=None, status="x")]
    res = E.evaluate_predictions(preds, recs, times=[0.01, 0.03])
    assert np.isnan(res.rows[1]["up_error_deg"]) and res.rows[1]["horizon_error"] == pytest.approx(0.0, abs=1e-9)
    s = res.summary
    assert s["n"] == 2 and s["up_error_deg"]["n"] == 1 and s["horizon_error"]["n"] == 2
    assert s["horizon_auc"] == pytest.approx(1.0) and s["time_s"]["median"] == pytest.approx(0.02)
    assert s["horizon_auc_interval"] == pytest.approx((1.0, 1.0))
    assert s["status"] == {"ok": 1, "x": 1}
    assert s["pitch_auc"][1.0] == pytest.approx(1.0)
    with pytest.raises(ValueError):
        E.evaluate_predictions(preds[:1], recs)


def test_confidences_are_kept_per_image_and_summarized_where_predictions_have_them():
    geo = camera.CameraGeometry.from_degrees(640, 480, 0.0, 3.0, 50.0)
    off = camera.CameraGeometry.from_degrees(640, 480, 15.0, 3.0, 50.0)  # its horizon is far off
    recs = [record_from_camera(n, geo) for n in "abc"]
    res = E.evaluate_predictions([prediction(geo, confidence=0.9), prediction(off, confidence=0.3), prediction(geo, confidence=0.1)], recs)
    assert [r["confidence"] for r in res.rows] == [0.9, 0.3, 0.1]
    c = res.summary["confidence"]
    assert c["good"] == pytest.approx(2 / 3) and c["auroc"] == pytest.approx(0.5)  # good {0.9, 0.1} against bad {0.3}
    assert [b["n"] for b in c["bins"]] == [1, 1, 0, 0, 1]
    line = report.confidence_line(c)
    assert "AUROC 0.500" in line and "[0.8, 1] 1 img 100%" in line and "[0.4, 0.6)" not in line
    assert "confidence" not in E.evaluate_predictions([prediction(geo)], recs[:1]).summary
    no_truth = record_from_camera("d", geo)
    no_truth.horizon = None  # confidences, but no horizon to judge them by
    assert "confidence" not in E.evaluate_predictions([prediction(geo, confidence=0.9)], [no_truth]).summary
    custom = report.confidence_line(M.confidence_reliability([0.2, 0.9], [0.0, 0.3], edges=(0.0, 0.5, 0.9)))
    assert "[0.5, 0.9] 1 img 0%" in custom and "[0, 0.5) 1 img 100%" in custom  # the last bin is the closed one
    assert E.csv_rows({"m": res})[1]["confidence"] == 0.3


def test_evaluate_times_the_method_and_passes_the_image():
    geo = camera.CameraGeometry.from_degrees(64, 48, 5.0, 0.0, 60.0)
    img = np.zeros((48, 64, 3), np.uint8)
    seen = []

    def method(image):
        seen.append(image.shape)
        return prediction(geo)

    res = E.evaluate(method, [record_from_camera("a", geo, img)])
    assert seen == [(48, 64, 3)] and res.rows[0]["time_s"] >= 0 and res.summary["horizon_auc"] == pytest.approx(1.0)
    assert "| x | 1 |" in report.format_summary("x", res.summary)


def test_york_urban_records_use_the_true_principal_point(yud_dir):
    from ctrlc_core.data.formats import read_york_urban_csv

    yud = read_york_urban_csv(yud_dir / "gt.csv")[:3]
    recs = E.records_from_york_urban(yud)
    for r, rec in zip(yud, recs):
        # the GT itself scores zero, although its principal point is not the centre
        pred = SimpleNamespace(zenith_vp=rec.zenith_vp, horizon=rec.horizon, vfov=rec.vfov, pitch=rec.pitch, roll=rec.roll)
        errs = E.image_errors(pred, rec)
        assert errs["horizon_error"] == pytest.approx(0.0, abs=1e-9) and errs["zenith_error_deg"] == pytest.approx(0.0, abs=1e-6)
        assert errs["pitch_error_deg"] == pytest.approx(0.0, abs=1e-9)
        assert not np.allclose(rec.K_n[:2, 2], 0.0)


# ---------------------------------------------------------------------------------------------
# A small fixture whose every metric is worked out by hand
# ---------------------------------------------------------------------------------------------

F_PX = 240.0 / np.tan(np.radians(30.0))  # 640 x 480, vertical FoV 60°: 415.692 px


def _hand_fixture():
    """Four upright 640x480 cameras (pitch 0, roll 0, FoV 60°) and four predictions: exact,
    pitch +2°, roll +4°, FoV 70°. The first prediction also classifies four segments."""
    truth = camera.CameraGeometry.from_degrees(640, 480, 0.0, 0.0, 60.0)
    recs = [record_from_camera(n, truth) for n in "abcd"]
    recs[0].horizontal_vps = np.array([[1.0, 0.0, 0.0]])  # the horizontal VP at infinity along x
    cams = [truth, camera.CameraGeometry.from_degrees(640, 480, 2.0, 0.0, 60.0),
            camera.CameraGeometry.from_degrees(640, 480, 0.0, 4.0, 60.0), camera.CameraGeometry.from_degrees(640, 480, 0.0, 0.0, 70.0)]
    preds = [prediction(c) for c in cams]
    t = np.tan(np.radians(3.5)) * 200  # a segment 3.5° off the vertical: between the 2° and 5° thresholds
    preds[0].segments_px = np.array([[100, 100, 100, 300], [500, 100, 500, 300], [100, 400, 500, 400], [300, 100, 300 + t, 300]])
    preds[0].vline_scores = np.array([0.9, 0.3, 0.8, 0.9])  # tp, fn, fp, ignored
    preds[0].hline_scores = np.array([0.1, 0.2, 0.7, 0.6])  # tn, tn, tp, fp
    return preds, recs


def test_hand_checked_metrics_on_four_images():
    preds, recs = _hand_fixture()
    res = E.evaluate_predictions(preds, recs, times=[0.1, 0.2, 0.3, 0.4])
    rows = {r["name"]: r for r in res.rows}
    # pitch +2°: the horizon moves by f tan 2° = 14.516 px at both borders, / 480
    assert rows["b"]["horizon_error"] == pytest.approx(415.692 * 0.0349208 / 480, rel=1e-4)
    assert rows["b"]["pitch_error_deg"] == pytest.approx(2.0) and rows["b"]["up_error_deg"] == pytest.approx(2.0)
    # roll +4°: the horizon turns about the centre: 320 tan 4° = 22.377 px at the borders
    assert rows["c"]["horizon_error"] == pytest.approx(320 * 0.0699268 / 480, rel=1e-4)
    assert rows["c"]["roll_error_deg"] == pytest.approx(4.0) and rows["c"]["up_error_deg"] == pytest.approx(4.0)
    # FoV 70°: an upright camera's horizon is the centre row whatever the FoV
    assert rows["d"]["horizon_error"] == pytest.approx(0.0, abs=1e-12) and rows["d"]["fov_error_deg"] == pytest.approx(10.0)
    s = res.summary
    assert s["up_error_deg"]["mean"] == pytest.approx(1.5) and s["up_error_deg"]["median"] == pytest.approx(1.0)
    assert s["fov_error_deg"]["mean"] == pytest.approx(2.5) and s["fov_error_deg"]["median"] == pytest.approx(0.0)
    # horizon AUC: errors (0, 0, 0.030242, 0.046618) on [0, 0.25]; y = 1/4 … 1:
    # (0.0302420 - 0)(0.50 + 0.75)/2 + (0.0466179 - 0.0302420)(0.75 + 1)/2 + (0.25 - 0.0466179) = 0.2366123
    assert s["horizon_auc"] == pytest.approx(0.2366123 / 0.25, abs=1e-6)
    # AUC@1/5/10° with the curve from (0, 0): errors (0, 0, 0, e) -> 0.75 up to e, then linear to 1
    assert s["pitch_auc"] == pytest.approx({1.0: 0.75, 5.0: 4.75 / 5, 10.0: 9.75 / 10})
    assert s["roll_auc"] == pytest.approx({1.0: 0.75, 5.0: 4.5 / 5, 10.0: 9.5 / 10})
    assert s["fov_auc"] == pytest.approx({1.0: 0.75, 5.0: 0.75, 10.0: 8.75 / 10})
    # up errors (0, 2, 4, 0): 0.5 up to 2 ... (0.5 + 0.75)/2 * 2 + (0.75 + 1)/2 * 2 + 1 * 1 = 4.0 at 5°
    assert s["up_auc"][5.0] == pytest.approx(4.0 / 5)
    # lines of image a: vertical tp 1, fn 1, fp 1 (the tilted one ignored); horizontal tn 2, tp 1, fp 1
    assert {k: rows["a"][f"vline_{k}"] for k in E.CONFUSION} == {"tp": 1, "fp": 1, "tn": 0, "fn": 1}
    assert s["vline_classification"] == pytest.approx({"accuracy": 1 / 3, "precision": 0.5, "recall": 0.5, "n": 3})
    assert s["hline_classification"] == pytest.approx({"accuracy": 0.75, "precision": 0.5, "recall": 1.0, "n": 4})
    assert "vline_tp" not in rows["b"] and s["refined"] is None and s["time_s"]["median"] == pytest.approx(0.25)


def test_tables_and_csv_rows_show_the_hand_numbers():
    preds, recs = _hand_fixture()
    s = E.evaluate_predictions(preds, recs).summary
    text = report.format_tables({"m": s}, {"m": [s, s]})
    row = next(l for l in text.splitlines() if l.startswith("| m |"))
    assert "| 1.50 / 1.00 | 0.50 / 0.00 | 1.00 / 0.00 | 2.50 / 0.00 | 94.64 | 33.33 | 75.00 | – |" in row
    assert "| m | 50.0 / 80.0 / 90.0 | 75.0 / 95.0 / 97.5 | 75.0 / 90.0 / 95.0 | 75.0 / 75.0 / 87.5 |" in text
    assert "per decoder layer, m:" in text and "| 2 | 4 |" in text
    rows = E.csv_rows({"m": E.evaluate_predictions(preds, recs)})
    assert len(rows) == 4 and list(rows[0]) == list(E.CSV_COLUMNS)
    assert rows[0]["vline_tp"] == 1 and rows[1]["vline_tp"] == "" and rows[1]["refined"] == ""


class _LookupCalibrator:
    """A stand-in calibrator: the image's grey level picks the predicted camera; two 'decoder
    layers', the first 3° of pitch off."""

    method = "network"

    def __init__(self, cams):
        self.cams = cams
        self.options = SimpleNamespace(max_side=2048)
        self.calls = 0

    def prepare(self, loaded):
        return loaded

    def _cal(self, loaded, pitch_off=0.0):
        from ctrlc_core.calibration import calibration_from_geometry

        c = self.cams[int(loaded.rgb[0, 0, 0])]
        c = camera.CameraGeometry(c.width, c.height, c.pitch + np.radians(pitch_off), c.roll, c.vfov)
        z = np.zeros(0)
        return calibration_from_geometry(c.zenith_vp, c.horizon, c.vfov, c.width, c.height, segments_px=np.zeros((0, 4)),
                                         vline_scores=z, hline_scores=z, vline_labels=z, hline_labels=z, method="network")

    def calibrate_prepared(self, prepared):
        self.calls += 1
        return [self._cal(p) for p in prepared]

    def calibrate_layers(self, prepared):
        self.calls += 1
        return [[self._cal(p, 3.0), self._cal(p)] for p in prepared]


def test_run_methods_scores_every_variant_on_the_same_images():
    from ctrlc_core.refine import DEFAULT_REFINE

    truth = camera.CameraGeometry.from_degrees(64, 48, 0.0, 0.0, 60.0)
    cams = {1: camera.CameraGeometry.from_degrees(64, 48, 2.0, 0.0, 60.0), 2: truth}
    recs = [record_from_camera(f"r{k}", truth, np.full((48, 64, 3), k, np.uint8)) for k in (1, 2)]
    recs.append(record_from_camera("tiny", truth, np.full((4, 4, 3), 2, np.uint8)))  # too small: left out
    net = _LookupCalibrator(cams)
    other = _LookupCalibrator({1: truth, 2: truth})
    seen = []
    run = E.run_methods(recs, [E.EvalMethod(net, {"net": None, "net+refine": DEFAULT_REFINE}, layers=True),
                               E.EvalMethod(other, {"other": None})], progress=lambda: seen.append(1))
    assert len(seen) == 3 and len(run.errors) == 1 and "small" in run.errors[0]
    assert [r.name for r in run.records] == ["r1", "r2"] and list(run.results) == ["net", "net+refine", "other"]
    assert net.calls == 2  # one forward per image serves both variants
    assert run.results["net"].column("pitch_error_deg") == pytest.approx([2.0, 0.0])
    assert run.results["other"].column("pitch_error_deg") == pytest.approx([0.0, 0.0])
    # no segments: the refinement falls back and says so; the answer is the network's
    assert run.results["net+refine"].summary["refined"] == 0 and run.results["net"].summary["refined"] is None
    assert run.results["net+refine"].column("pitch_error_deg") == pytest.approx([2.0, 0.0])
    layers = run.layer_results["net"]
    assert len(layers) == 2 and layers[0].column("pitch_error_deg") == pytest.approx([5.0, 3.0])
    assert "other" not in run.layer_results and set(run.curves()) == {"net", "net+refine", "other"}
    with pytest.raises(ValueError):
        E.run_methods(recs, [])
def test_second_ground_truth_horizon_is_scored_only_where_a_record_has_one():
    geo = camera.CameraGeometry.from_degrees(640, 480, 5.0, 2.0, 50.0)
    shifted = camera.CameraGeometry.from_degrees(640, 480, 6.0, 2.0, 50.0)
    with_b = record_from_camera("a", geo)
    with_b.horizon_nonorthogonal = shifted.horizon
    plain = record_from_camera("b", geo)
    res = E.evaluate_predictions([prediction(geo), prediction(geo)], [with_b, plain])
    # by hand: the vertical gap between the two horizons at the borders, over the height
    gap = np.abs(camera.horizon_border_points_px(shifted.horizon, 640, 480)[:, 1]
                 - camera.horizon_border_points_px(geo.horizon, 640, 480)[:, 1]).max() / 480
    assert res.rows[0]["horizon_error_nonorthogonal"] == pytest.approx(gap) and gap > 0.01
    assert res.rows[0]["horizon_error"] == pytest.approx(0.0, abs=1e-9)
    assert "horizon_error_nonorthogonal" not in res.rows[1]
    s = res.summary
    assert s["horizon_auc_nonorthogonal"] == pytest.approx(1.0 - gap / 0.25, abs=1e-9)
    assert "horizon_auc_nonorthogonal" not in E.evaluate_predictions([prediction(geo)], [plain]).summary
