"""Evaluation runner: known predictions give known errors; only existing ground truth is scored."""

from types import SimpleNamespace

import numpy as np
import pytest

from ctrlc_core import camera
from ctrlc_core import evaluate as E


def prediction(geo: camera.CameraGeometry, **kw):
    fields = dict(zenith_vp=geo.zenith_vp, horizon=geo.horizon, vfov=geo.vfov, pitch=geo.pitch, roll=geo.roll, status="ok")
    fields.update(kw)
    return SimpleNamespace(**fields)


def test_exact_prediction_has_zero_errors_and_perturbations_show_up():
    geo = camera.CameraGeometry.from_degrees(640, 480, 10.0, -5.0, 60.0)
    rec = E.record_from_camera("a", geo)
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
    recs = [E.record_from_camera("a", geo), E.record_from_camera("b", geo)]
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


def test_evaluate_times_the_method_and_passes_the_image():
    geo = camera.CameraGeometry.from_degrees(64, 48, 5.0, 0.0, 60.0)
    img = np.zeros((48, 64, 3), np.uint8)
    seen = []

    def method(image):
        seen.append(image.shape)
        return prediction(geo)

    res = E.evaluate(method, [E.record_from_camera("a", geo, img)])
    assert seen == [(48, 64, 3)] and res.rows[0]["time_s"] >= 0 and res.summary["horizon_auc"] == pytest.approx(1.0)
    assert "| x | 1 |" in E.format_summary("x", res.summary)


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


def test_second_ground_truth_horizon_is_scored_only_where_a_record_has_one():
    geo = camera.CameraGeometry.from_degrees(640, 480, 5.0, 2.0, 50.0)
    shifted = camera.CameraGeometry.from_degrees(640, 480, 6.0, 2.0, 50.0)
    with_b = E.record_from_camera("a", geo)
    with_b.horizon_nonorthogonal = shifted.horizon
    plain = E.record_from_camera("b", geo)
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
