import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ctrlc_core import camera
from ctrlc_core import labels as LB
from ctrlc_core import lines as L
from ctrlc_core.data.formats import read_york_urban_csv
from ctrlc_core.metrics import matched_direction_errors_deg


def _segments_towards(vp, n, rng, jitter_deg=0.0):
    """n normalized segments whose lines pass through homogeneous vp (optionally rotated a little)."""
    segs = []
    for _ in range(n):
        p = rng.uniform(-0.9, 0.9, 2)
        d = vp[:2] - p * vp[2]  # direction towards vp (works at infinity)
        d = d / np.linalg.norm(d)
        a = np.radians(rng.uniform(-jitter_deg, jitter_deg))
        d = np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]]) @ d
        length = rng.uniform(0.05, 0.3)
        segs.append(np.concatenate([p, p + length * d]))
    return np.array(segs)


def _scene(seed=0, n_each=60, n_clutter=40):
    rng = np.random.default_rng(seed)
    cam = camera.CameraGeometry.from_degrees(640, 480, 8.0, -5.0, 60.0)
    rot = cam.rotation @ camera.rotation_world_to_camera(0.0, 0.0, np.radians(35.0)).T  # yaw 35°
    k_n = camera.intrinsics_normalized(cam.focal_n)
    hvps = camera.unit(np.stack([k_n @ rot[:, 0], k_n @ rot[:, 2]]))
    segs = np.concatenate(
        [
            _segments_towards(cam.zenith_vp, n_each, rng),
            _segments_towards(hvps[0], n_each, rng),
            _segments_towards(hvps[1], n_each, rng),
            rng.uniform(-1, 1, (n_clutter, 4)),
        ]
    )
    truth = np.repeat([0, 1, 2, -1], [n_each, n_each, n_each, n_clutter])
    return cam, hvps, segs, truth


def test_point_line_distance_matches_definition_and_handles_infinity():
    rng = np.random.default_rng(0)
    lines, points = rng.normal(size=(7, 3)), rng.normal(size=(5, 3))
    points[0, 2] = 0.0  # a point at infinity
    d = LB.point_line_distance(lines, points)
    assert d.shape == (7, 5)
    for i in range(7):
        for j in range(5):
            expected = abs(points[j] @ lines[i]) / (np.linalg.norm(points[j]) * np.linalg.norm(lines[i]))
            assert np.isclose(d[i, j], expected)
    # a horizontal line y = 0.5 meets the point at infinity in the x direction
    assert LB.point_line_distance([0, 1, -0.5], [1, 0, 0])[0, 0] == 0.0
    assert LB.point_line_distance([0, 0, 0], [1, 0, 0])[0, 0] == 1.0


def test_classification_thresholds():
    d = np.array([0.0, LB.POSITIVE_THRESHOLD, 0.05, LB.NEGATIVE_THRESHOLD, 0.5, np.nan])
    assert LB.classify_distance(d).tolist() == [1, 1, -1, 0, 0, -1]
    assert np.isclose(LB.POSITIVE_THRESHOLD, np.sin(np.radians(2))) and np.isclose(LB.NEGATIVE_THRESHOLD, np.sin(np.radians(5)))
    assert LB.classify_distance([0.05], positive=0.06).tolist() == [1]


@settings(max_examples=200, deadline=None)
@given(st.lists(st.floats(0, 0.2), min_size=2, max_size=2))
def test_label_against_any_is_max_under_negative_ignored_positive(ds):
    line = np.array([[0.0, 1.0, 0.0]])
    # points on the line x-axis direction tilted to the given distances: v = (cos t, 0, sin t) has d = |sin t|
    points = np.array([[np.sqrt(1 - d * d), 0.0, d] for d in ds])
    per_point = LB.convergence_labels(line, points)[0]
    rank = {0: 0, -1: 1, 1: 2}
    expected = max(per_point, key=lambda x: rank[x])
    assert LB.label_against_any(line, points)[0] == expected
    assert LB.label_against_any(line, np.zeros((0, 3)))[0] == -1


def test_trace_recovers_the_true_vps_and_labels_lines():
    cam, hvps, segs, truth = _scene()
    lines, lengths = L.segments_to_lines(segs), L.segment_lengths(segs)
    tr = LB.trace_labels(lines, lengths, cam.zenith_vp, cam.horizon, seed=0)
    assert tr.status == "ok", tr.messages
    # the VPs' 3-D directions are close to the truth (a stray clutter line within δ0 can pull a
    # candidate of larger support a little away from the exact VP: that is the paper's rule)
    k_inv = np.linalg.inv(camera.intrinsics_normalized(cam.focal_n))
    errors = matched_direction_errors_deg(tr.horizontal_vps @ k_inv.T, hvps @ k_inv.T)
    assert len(errors) == 2 and errors.max() < 2.5
    # and the two VPs' inliers contain both families of lines
    assert (tr.first_inliers | tr.second_inliers)[(truth == 1) | (truth == 2)].all()
    # stage bookkeeping
    assert tr.candidates.shape == (LB.DEFAULT_NUM_PAIRS, 3) and tr.pair_index.shape == (LB.DEFAULT_NUM_PAIRS, 2)
    assert np.all(tr.pair_index[:, 0] != tr.pair_index[:, 1])
    assert np.all(tr.horizon_distance[tr.near_horizon] <= LB.HORIZON_THRESHOLD)
    assert np.all(tr.support[~tr.near_horizon] == 0)
    assert tr.first_index == int(np.argmax(tr.support)) or np.isclose(tr.support[tr.first_index], tr.support.max())
    assert np.array_equal(tr.removed, tr.first_inliers) and not (tr.second_inliers & tr.removed).any()
    assert tr.support[tr.first_index] >= tr.second_support[tr.second_index]
    # labels against the truth
    assert np.all(tr.zenith_labels[truth == 0] == 1)
    assert np.all(tr.zenith_labels[truth == 1] != 1) and np.all(tr.zenith_labels[truth == 2] != 1)
    assert np.all(tr.horizontal_labels[(truth == 1) | (truth == 2)] == 1)
    assert np.all(tr.horizontal_labels[truth == 0] == 0)
    counts = tr.label_counts()
    assert counts["zenith"]["positive"] >= 60 and sum(counts["horizontal"].values()) == len(lines)
    summary = tr.summary()  # one line per stage, numbered as the stepper's timeline, then the status
    assert len(summary) == len(LB.TRACE_STAGES) + 1 == 10
    assert [line.split('.')[0] for line in summary[:-1]] == [str(n) for n in range(1, 10)]


def test_trace_is_deterministic_per_seed():
    cam, _, segs, _ = _scene(seed=3)
    args = (L.segments_to_lines(segs), L.segment_lengths(segs), cam.zenith_vp, cam.horizon)
    a, b, c = LB.trace_labels(*args, seed=5), LB.trace_labels(*args, seed=5), LB.trace_labels(*args, seed=6)
    assert np.array_equal(a.pair_index, b.pair_index) and np.array_equal(a.horizontal_labels, b.horizontal_labels)
    assert not np.array_equal(a.pair_index, c.pair_index)


def test_vectorised_trace_equals_the_plain_loop_reference():
    cam, _, segs, _ = _scene(seed=1, n_each=25, n_clutter=20)
    lines, lengths = L.segments_to_lines(segs), L.segment_lengths(segs)
    tr = LB.trace_labels(lines, lengths, cam.zenith_vp, cam.horizon, num_pairs=300, seed=2)
    first, second = LB.reference_pseudo_vps_loop(lines, lengths, cam.horizon, tr.pair_index)
    # equal support (ties between candidates with the same inlier set may pick another index)
    assert np.isclose(tr.support[first], tr.support[tr.first_index])
    assert np.isclose(tr.second_support[second], tr.second_support[tr.second_index])


def test_calibrated_horizon_test_option():
    cam, hvps, segs, _ = _scene(seed=2)
    tr = LB.trace_labels(L.segments_to_lines(segs), L.segment_lengths(segs), cam.zenith_vp, cam.horizon, focal_n=cam.focal_n)
    assert tr.status == "ok" and tr.params["focal_n"] == cam.focal_n
    k_n = camera.intrinsics_normalized(cam.focal_n)
    dirs = camera.unit(tr.candidates[tr.near_horizon] @ np.linalg.inv(k_n).T)
    assert np.all(np.abs(dirs @ cam.up) <= LB.HORIZON_THRESHOLD + 1e-12)


@pytest.mark.parametrize("n", [0, 1])
def test_degenerate_too_few_lines(n):
    cam = camera.CameraGeometry.from_degrees(640, 480, 0, 0, 60)
    lines = np.array([[0.0, 1.0, 0.1]])[:n]
    tr = LB.trace_labels(lines, np.ones(n), cam.zenith_vp, cam.horizon)
    assert tr.status == "too_few_lines" and len(tr.horizontal_vps) == 0
    assert tr.zenith_labels.shape == (n,) and np.all(tr.horizontal_labels == -1)


def test_degenerate_all_parallel_and_no_candidate_near_horizon():
    cam = camera.CameraGeometry.from_degrees(640, 480, 20.0, 0.0, 60.0)  # horizon well below centre
    # parallel horizontal lines: they meet at (1, 0, 0), on this horizon (it is horizontal)
    lines = np.array([[0.0, 1.0, c] for c in np.linspace(-0.8, 0.8, 10)])
    tr = LB.trace_labels(lines, np.ones(10), cam.zenith_vp, cam.horizon, num_pairs=50)
    assert tr.candidate_at_infinity[tr.candidate_valid].all()
    assert any("parallel" in m for m in tr.messages)
    assert tr.status in ("ok", "one_vp") and np.all(tr.horizontal_labels == 1)
    # tilted parallel lines meet at infinity off the horizon: no candidate survives
    tilted = camera.unit(np.array([[1.0, 1.0, c] for c in np.linspace(-0.8, 0.8, 10)]))
    tr = LB.trace_labels(tilted, np.ones(10), cam.zenith_vp, cam.horizon, num_pairs=50)
    assert tr.status == "no_candidate_near_horizon" and np.all(tr.horizontal_labels == -1)
    assert tr.zenith_labels.shape == (10,)


def test_degenerate_identical_lines_and_bad_values():
    cam, _, segs, _ = _scene(seed=4, n_each=20, n_clutter=0)
    lines, lengths = L.segments_to_lines(segs), L.segment_lengths(segs)
    same = np.repeat(lines[:1], 5, axis=0)
    tr = LB.trace_labels(same, np.ones(5), cam.zenith_vp, cam.horizon, num_pairs=20)
    assert tr.status == "no_candidates"
    bad_lines = lines.copy()
    bad_lines[0] = np.nan
    bad_lines[1] = 0.0
    bad_lengths = lengths.copy()
    bad_lengths[2] = 0.0
    bad_lengths[3] = np.nan
    tr = LB.trace_labels(bad_lines, bad_lengths, cam.zenith_vp, cam.horizon)
    assert tr.valid[:4].tolist() == [False] * 4 and tr.valid[4:].all()
    assert np.all(tr.zenith_labels[:4] == -1) and np.all(tr.horizontal_labels[:4] == -1)
    assert not np.isin(tr.pair_index, [0, 1, 2, 3]).any()
    assert tr.status == "ok" and "ignored" in tr.messages[0]


def _york_urban_pseudo_vp_errors(yud_dir):
    errors, counts = [], []
    for rec in read_york_urban_csv(yud_dir / "gt.csv"):
        image = cv2.imread(str(rec.image_path))
        assert image is not None, rec.image_path
        ls = L.extract_lines(image[:, :, ::-1])
        tr = LB.trace_labels(ls.lines, ls.lengths, rec.zenith_vp, rec.horizon, seed=0)
        errors.extend(matched_direction_errors_deg(rec.direction_from_point(tr.horizontal_vps), rec.horizontal_dirs))
        counts.append(tr.label_counts())
    return np.array(errors), counts


def test_york_urban_pseudo_vps_match_true_horizontal_vps(yud_dir):
    errors, counts = _york_urban_pseudo_vp_errors(yud_dir)
    assert len(errors) >= 95  # two VPs on (nearly) every one of the 51 images
    assert np.median(errors) <= 2.0
    assert sum(c["zenith"]["positive"] for c in counts) > 51 * 20


def test_matched_direction_errors_is_one_to_one():
    truth = np.eye(3)[:2]
    # both predictions nearest the first truth: the matching still uses each truth once
    pred = camera.unit(np.array([[1.0, 0.05, 0.0], [1.0, 0.3, 0.0]]))
    errs = matched_direction_errors_deg(pred, truth)
    assert errs.shape == (2,) and errs.max() > 45
    assert np.allclose(matched_direction_errors_deg(-truth[::-1], truth), 0)
    assert len(matched_direction_errors_deg(truth[:1], truth)) == 1


def test_zenith_at_infinity_labels_vertical_lines():
    cam = camera.CameraGeometry.from_degrees(640, 480, 0.0, 5.0, 60.0)  # pitch 0: zenith VP at infinity
    assert abs(cam.zenith_vp[2]) < 1e-12
    rng = np.random.default_rng(0)
    segs = _segments_towards(cam.zenith_vp, 30, rng)
    segs = np.concatenate([segs, _segments_towards(np.array([1.0, 0.2, 0.5]), 30, rng)])
    tr = LB.trace_labels(L.segments_to_lines(segs), L.segment_lengths(segs), cam.zenith_vp, cam.horizon)
    assert np.all(tr.zenith_labels[:30] == 1) and np.all(tr.zenith_labels[30:] != 1)
    assert np.all(np.isfinite(tr.zenith_distance))


def test_lengths_of_the_wrong_shape_are_refused():
    """A lengths array with more (or fewer) entries than lines used to be cut silently."""
    cam, _, segs, _ = _scene(seed=6, n_each=20, n_clutter=5)
    lines, lengths = L.segments_to_lines(segs), L.segment_lengths(segs)
    for bad in (np.append(lengths, 1.0), lengths[:-1], lengths[:, None]):
        with pytest.raises(ValueError, match="lengths must have shape"):
            LB.trace_labels(lines, bad, cam.zenith_vp, cam.horizon)
    with pytest.raises(ValueError, match="segments must have shape"):
        LB.trace_labels(lines, lengths, cam.zenith_vp, cam.horizon, segments=segs[:-1])


def test_infinite_lengths_are_invalid_like_nan_lines():
    """An infinite length used to count as a weight (it won every support); now the line is
    invalid: labelled -1, in no pair, in no inlier set, and the VPs are those without it."""
    cam, hvps, segs, _ = _scene(seed=7, n_each=40, n_clutter=10)
    lines, lengths = L.segments_to_lines(segs), L.segment_lengths(segs)
    bad = lengths.copy()
    bad[[3, 50]] = [np.inf, -np.inf]
    tr = LB.trace_labels(lines, bad, cam.zenith_vp, cam.horizon, seed=1)
    assert not tr.valid[3] and not tr.valid[50] and tr.valid.sum() == len(lines) - 2
    assert tr.zenith_labels[3] == tr.horizontal_labels[3] == LB.IGNORE
    assert not np.isin(tr.pair_index, [3, 50]).any()
    assert not tr.near_inliers[[3, 50]].any() and not tr.first_inliers[[3, 50]].any()
    assert np.isfinite(tr.support).all() and np.isfinite(tr.second_support).all()
    # the same as dropping the two lines by hand (same valid-index order -> same pairs)
    nan_lines = lines.copy()
    nan_lines[[3, 50]] = np.nan
    ref = LB.trace_labels(nan_lines, lengths, cam.zenith_vp, cam.horizon, seed=1)
    np.testing.assert_array_equal(tr.pair_index, ref.pair_index)
    assert (tr.first_index, tr.second_index) == (ref.first_index, ref.second_index)


def test_trace_keeps_each_candidates_inliers_and_the_second_pass():
    """The additions for the label stepper, against a direct computation from the definitions."""
    cam, _, segs, _ = _scene(seed=8, n_each=40, n_clutter=20)
    lines, lengths = L.segments_to_lines(segs), L.segment_lengths(segs)
    lines[5] = np.nan  # an invalid line must be in no inlier set
    tr = LB.trace_labels(lines, lengths, cam.zenith_vp, cam.horizon, num_pairs=400, seed=3, segments=segs)
    assert tr.status == "ok"
    np.testing.assert_array_equal(tr.segments, segs)
    np.testing.assert_array_equal(tr.near_index, np.flatnonzero(tr.near_horizon))
    thr = tr.params["inlier_threshold"]
    unit_lines = lines / np.linalg.norm(lines, axis=1, keepdims=True)
    for k in range(len(tr.candidates)):
        v = tr.candidates[k]
        expected = np.abs(unit_lines @ v) / np.linalg.norm(v) <= thr if tr.candidate_valid[k] else np.zeros(len(lines), bool)
        expected &= tr.valid
        inl = tr.candidate_inliers(k)
        np.testing.assert_array_equal(inl, expected)
        if tr.near_horizon[k]:
            assert tr.inlier_count[k] == expected.sum()
            assert tr.support[k] == pytest.approx(lengths[expected].sum())
    i, j = tr.pair_index.T
    np.testing.assert_array_equal(tr.second_excluded, tr.removed[i] | tr.removed[j])
    keep = tr.valid & ~tr.removed
    for k in np.flatnonzero(tr.near_horizon):
        inl = tr.candidate_inliers(k) & keep
        want = 0 if tr.second_excluded[k] else inl.sum()
        assert tr.second_inlier_count[k] == want
        assert tr.second_support[k] == pytest.approx(0.0 if tr.second_excluded[k] else lengths[inl].sum())
    assert not tr.near_horizon[~tr.near_horizon].any() and (tr.second_inlier_count[~tr.near_horizon] == 0).all()
    assert tr.second_inlier_count[tr.second_index] == tr.second_inliers.sum()
    with pytest.raises(IndexError):
        tr.candidate_inliers(len(tr.candidates))
