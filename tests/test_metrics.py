"""Every metric against hand-computed cases."""

import numpy as np
import pytest

from ctrlc_core import camera
from ctrlc_core import metrics as M


def test_up_direction_errors_hand_cases():
    up = np.array([[0, -1, 0], [0, -1, 0], [0, -1, 0], [0, -2, 0]], dtype=float)
    pred = np.array([[0, -1, 0], [1, -1, 0], [0, 1, 0], [0, -1, np.tan(np.radians(10))]])
    np.testing.assert_allclose(M.up_direction_errors_deg(pred, up), [0.0, 45.0, 180.0, 10.0], atol=1e-9)


def test_angle_errors_are_absolute_wrapped_degrees_of_radian_inputs():
    pred = np.radians([10.0, -5.0, 179.0, 0.0])
    true = np.radians([7.0, 5.0, -179.0, 360.0])
    np.testing.assert_allclose(M.angle_errors_deg(pred, true), [3.0, 10.0, 2.0, 0.0], atol=1e-9)


def test_horizon_error_is_the_larger_border_gap_over_the_height():
    w, h = 640, 480

    def line_px(y_left, y_right):
        return camera.horizon_from_border_points_px(np.array([[0.0, y_left], [w, y_right]]), w, h)

    truth = line_px(240, 240)
    # 24 px lower at the left border, 48 px higher at the right: max(24, 48) / 480 = 0.1
    assert M.horizon_errors(line_px(264, 192), truth, w, h)[0] == pytest.approx(0.1)
    assert M.horizon_errors(truth, truth, w, h)[0] == pytest.approx(0.0, abs=1e-12)
    # the borders are the true ones (x = 0 and x = W), not x_n = ±1: a tilted line shows the difference
    tilted = line_px(100, 380)
    assert M.horizon_errors(tilted, truth, w, h)[0] == pytest.approx(140 / 480)
    # vectorised, and the line's sign does not matter
    e = M.horizon_errors(np.stack([tilted, -tilted]), np.stack([truth, truth]), w, h)
    np.testing.assert_allclose(e, [140 / 480, 140 / 480])


def test_horizon_auc_hand_cases():
    # x = [0, 0.1, 0.25], y = [0.5, 1, 1]: 0.1 * 0.75 + 0.15 * 1 = 0.225, / 0.25 = 0.9
    assert M.horizon_auc([0.1, 0.0]) == pytest.approx(0.9)
    assert M.horizon_auc([0.0, 0.0]) == pytest.approx(1.0)
    # errors beyond 0.25 are clipped: x = [0.25, 0.25, 0.25], no area
    assert M.horizon_auc([0.3, 1.0]) == pytest.approx(0.0)
    # one error of 0.05: x = [0.05, 0.25], y = [1, 1] -> 0.2 / 0.25 = 0.8 (the curve starts at e_1)
    assert M.horizon_auc([0.05]) == pytest.approx(0.8)
    assert np.isnan(M.horizon_auc([]))



def test_horizon_auc_interval_brackets_the_auc_and_narrows_with_more_images():
    rng = np.random.default_rng(3)
    few = rng.exponential(0.03, 50)
    many = rng.exponential(0.03, 2000)
    lo, hi = M.horizon_auc_interval(few)
    assert lo < M.horizon_auc(few) < hi
    lo2, hi2 = M.horizon_auc_interval(many, resamples=300)
    assert hi2 - lo2 < 0.5 * (hi - lo)
    assert M.horizon_auc_interval(few) == (lo, hi)  # deterministic per seed
    lo50, hi50 = M.horizon_auc_interval(few, level=0.5)
    assert lo < lo50 < M.horizon_auc(few) < hi50 < hi
    assert M.horizon_auc_interval(np.append(few, [np.nan, np.inf])) == (lo, hi)  # non-finite errors left out
    assert M.horizon_auc_interval([0.02] * 10) == pytest.approx((0.92, 0.92))  # no spread, no interval
    assert all(np.isnan(M.horizon_auc_interval([])))
    assert all(np.isnan(M.horizon_auc_interval([0.05])))
    with pytest.raises(ValueError):
        M.horizon_auc_interval(few, level=1.5)

def test_paired_auc_change_matches_a_plain_loop_and_is_tighter_than_two_intervals():
    """The vectorised paired bootstrap against a loop over the same draws with horizon_auc; a
    small, consistent improvement on the same images is resolved, where the two unpaired
    intervals overlap."""
    rng = np.random.default_rng(5)
    before = rng.exponential(0.04, 80)
    after = before * 0.9  # every image a little better
    change, lo, hi = M.horizon_auc_change_interval(before, after, resamples=400, seed=2)
    assert change == pytest.approx(M.horizon_auc(after) - M.horizon_auc(before))
    draws = np.random.default_rng(2).integers(0, 80, size=(400, 80))
    loop = np.array([M.horizon_auc(after[d]) - M.horizon_auc(before[d]) for d in draws])
    assert (lo, hi) == pytest.approx(tuple(np.percentile(loop, [2.5, 97.5])))
    assert 0 < lo < change < hi
    b_lo, b_hi = M.horizon_auc_interval(before)
    a_lo, a_hi = M.horizon_auc_interval(after)
    assert a_lo < b_hi  # the unpaired intervals overlap ...
    assert hi - lo < 0.5 * min(b_hi - b_lo, a_hi - a_lo)  # ... the paired one is far narrower
    # a failure (no horizon) on one side is a miss there, not an image left out
    failed = after.copy()
    failed[:8] = np.nan
    d_failed = M.horizon_auc_change_interval(before, failed)[0]
    assert d_failed == pytest.approx(M.horizon_auc(np.where(np.isnan(failed), 0.25, failed)) - M.horizon_auc(before))
    assert d_failed < change
    none = M.horizon_auc_change_interval(np.append(before, np.nan), np.append(after, np.nan), resamples=400, seed=2)
    assert none == pytest.approx((change, lo, hi))  # no error on either side: left out
    same = M.horizon_auc_change_interval(before, before)
    assert same == pytest.approx((0.0, 0.0, 0.0))
    with pytest.raises(ValueError):
        M.horizon_auc_change_interval(before, after[:10])


def test_auc_at_degrees_hand_cases():
    aucs = M.auc_at_deg([0.5, 2.0, 20.0])
    # t = 1: points (0,0), (0.5,1/3), (1,1/3): 0.5*(1/6) + 0.5*(1/3) = 0.25
    assert aucs[1.0] == pytest.approx(0.25)
    # t = 5: + (2, 2/3), (5, 2/3): 1/12 + 1.5*0.5 + 3*(2/3) = 2.8333 / 5
    assert aucs[5.0] == pytest.approx((1 / 12 + 0.75 + 2.0) / 5)
    # t = 10: + (10, 2/3): 2.8333 + 5*(2/3) over 10
    assert aucs[10.0] == pytest.approx((1 / 12 + 0.75 + 2.0 + 10 / 3) / 10)
    assert M.auc_at_deg([0.0, 0.0], thresholds=(1,))[1.0] == pytest.approx(1.0)
    assert M.auc_at_deg([30.0], thresholds=(10,))[10.0] == pytest.approx(0.0)
    assert np.isnan(M.auc_at_deg([])[1.0])


def test_mean_median_ignores_nan():
    s = M.mean_median([1.0, 2.0, 6.0, np.nan])
    assert s == {"mean": 3.0, "median": 2.0, "n": 3}
    assert M.mean_median([np.nan])["n"] == 0


def test_confidence_reliability_against_pair_counts_and_a_hand_table():
    """The AUROC against a count over every (good, bad) pair, ties half; the bins against direct
    counts; pairs with a NaN left out."""
    rng = np.random.default_rng(3)
    conf = np.round(rng.uniform(0, 1, 200), 1)  # rounded: many ties
    err = np.abs(rng.normal(0.0, 0.05, 200)) + 0.1 * (1.0 - conf) * rng.uniform(0, 1, 200)
    r = M.confidence_reliability(np.append(conf, [np.nan, 0.5]), np.append(err, [0.0, np.nan]))
    good = err <= 0.05
    pairs = conf[good][:, None] - conf[~good][None, :]
    assert r["n"] == 200 and r["good"] == pytest.approx(good.mean())
    assert r["auroc"] == pytest.approx(((pairs > 0).sum() + 0.5 * (pairs == 0).sum()) / pairs.size)
    assert 0.5 < r["auroc"] < 1.0  # confidence tied to the error by construction
    assert sum(b["n"] for b in r["bins"]) == 200
    top = r["bins"][-1]
    assert (top["lo"], top["hi"]) == (0.8, 1.0) and top["n"] == int((conf >= 0.8).sum())  # 1.0 falls in the last bin
    assert top["good"] == pytest.approx(good[conf >= 0.8].mean())
    assert top["horizon_auc"] == pytest.approx(M.horizon_auc(err[conf >= 0.8]))
    hand = M.confidence_reliability([0.9, 0.9, 0.1, 0.5], [0.01, 0.2, 0.3, 0.04], edges=(0.0, 0.5, 1.0))
    assert hand["auroc"] == pytest.approx(0.625)  # good {0.9, 0.5} over bad {0.9, 0.1}: 0.5 + 1 + 0 + 1 of 4 pairs
    assert [(b["n"], b["good"]) for b in hand["bins"]] == [(1, 0.0), (3, pytest.approx(2 / 3))]
    assert np.isnan(M.confidence_reliability([0.2, 0.9], [0.0, 0.01])["auroc"])  # no bad answer
    with pytest.raises(ValueError):
        M.confidence_reliability([0.5], [0.1, 0.2])


def test_line_classification_accuracy_hand_case():
    scores = np.array([0.9, 0.2, 0.6, 0.4, 0.8, 0.1])
    labels = np.array([1, 0, 0, 1, -1, 0])  # the fifth is ignored
    r = M.line_classification_accuracy(scores, labels)
    # predictions 1,0,1,0 on labels 1,0,0,1 (then 0 on 0): right 1st, 2nd, 6th -> 3/5
    assert r["n"] == 5 and r["accuracy"] == pytest.approx(3 / 5)
    assert r["precision"] == pytest.approx(1 / 2) and r["recall"] == pytest.approx(1 / 2)
    hard = M.line_classification_accuracy(np.array([1, 1, 0]), np.array([1, 0, 0]))
    assert hard["accuracy"] == pytest.approx(2 / 3)
    assert np.isnan(M.line_classification_accuracy(np.array([0.1]), np.array([-1]))["accuracy"])


def test_matched_direction_errors_still_one_to_one():
    truth = np.eye(3)
    assert np.allclose(M.matched_direction_errors_deg(truth[[2, 0]], truth), 0.0)


def test_the_bootstrap_interval_is_the_percentiles_of_resampled_aucs():
    """The vectorised bootstrap against its definition: the same index draws, each resample's
    horizon_auc one by one, then the percentiles."""
    e = np.abs(np.random.default_rng(4).normal(0, 0.1, 37))
    e[3] = 0.4  # beyond max_error: clipped
    draws = np.random.default_rng(9).integers(0, len(e), size=(300, len(e)))
    aucs = [M.horizon_auc(e[d]) for d in draws]
    want = np.percentile(aucs, [2.5, 97.5])
    np.testing.assert_allclose(M.horizon_auc_interval(e, resamples=300, seed=9), want, atol=1e-12)
