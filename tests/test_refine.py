"""Line-score refinement (ctrlc_core/refine.py) on exact synthetic line sets: lines drawn through
known VPs (with angular noise), outliers with high scores, and the fallback to the network."""

import json
import math

import numpy as np
import pytest

from ctrlc_core import camera
from ctrlc_core import metrics as M
from ctrlc_core import refine as R
from ctrlc_core.calibration import calibration_from_geometry

W, H = 640, 480


def segments_through(vp, n, rng, noise_deg=0.3, length=(0.2, 0.6)):
    """n normalized segments whose midpoints are uniform over the image and whose directions
    point at the homogeneous point vp, turned by N(0, noise_deg)."""
    ax, ay = W / min(W, H), H / min(W, H)
    m = np.stack([rng.uniform(-ax, ax, n), rng.uniform(-ay, ay, n)], axis=1)
    d = vp[:2][None] - vp[2] * m
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    t = np.radians(rng.normal(0.0, noise_deg, n))
    d = np.stack([np.cos(t) * d[:, 0] - np.sin(t) * d[:, 1], np.sin(t) * d[:, 0] + np.cos(t) * d[:, 1]], axis=1)
    half = rng.uniform(*length, n)[:, None] / 2
    return np.concatenate([m - d * half, m + d * half], axis=1)


class Scene:
    """A camera (pitch 12°, roll -6°, FoV 60°), its zenith VP and two orthogonal horizontal VPs
    (30° of yaw), 30 vertical lines, 40 + 25 horizontal ones and 20 outliers of random direction
    that the 'network' scores high on both classes."""

    def __init__(self, seed=0, noise_deg=0.3, outlier_scores=(0.6, 1.0), pitch_deg=12.0):
        rng = np.random.default_rng(seed)
        self.geo = camera.CameraGeometry.from_degrees(W, H, pitch_deg, -6.0, 60.0)
        k, r = camera.intrinsics_normalized(self.geo.focal_n), self.geo.rotation
        yaw = math.radians(30.0)
        self.hvps = camera.unit(np.stack([k @ r @ np.array([math.cos(yaw), 0.0, math.sin(yaw)]),
                                          k @ r @ np.array([-math.sin(yaw), 0.0, math.cos(yaw)])]))
        self.zenith = self.geo.zenith_vp
        ax = W / H
        m = np.stack([rng.uniform(-ax, ax, 20), rng.uniform(-1, 1, 20)], axis=1)
        phi = rng.uniform(0, np.pi, 20)
        out = np.concatenate([m, m + 0.4 * np.stack([np.cos(phi), np.sin(phi)], axis=1)], axis=1)
        self.segments = np.concatenate([segments_through(self.zenith, 30, rng, noise_deg),
                                        segments_through(self.hvps[0], 40, rng, noise_deg),
                                        segments_through(self.hvps[1], 25, rng, noise_deg), out])
        lo, hi = outlier_scores
        self.pv = np.concatenate([np.full(30, 0.9), np.full(65, 0.05), rng.uniform(lo, hi, 20)])
        self.ph = np.concatenate([np.full(30, 0.05), np.full(65, 0.9), rng.uniform(0.0, 0.4, 20)])
        # the "network": 4° more pitch, 4° more roll, the true FoV
        self.net = camera.CameraGeometry.from_degrees(W, H, pitch_deg + 4.0, -2.0, 60.0)

    def kinv(self):
        f = self.geo.focal_n
        return np.diag([1 / f, 1 / f, 1.0])

    def zenith_error_deg(self, v):
        return float(M.direction_angles_deg(self.kinv() @ v, self.kinv() @ self.zenith)[0, 0])

    def run(self, **kw):
        return R.refine_lines(self.segments, self.pv, self.ph, self.net.zenith_vp, self.net.horizon, self.geo.vfov,
                              W, H, R.RefineParams(**kw))


@pytest.fixture(scope="module")
def scene():
    return Scene()


def test_exact_lines_give_the_vp_exactly():
    rng = np.random.default_rng(1)
    vp = camera.unit(np.array([0.4, -3.0, 1.0]))
    segs = segments_through(vp, 12, rng, noise_deg=0.0)
    lines = camera.unit(np.cross(np.c_[segs[:, :2], np.ones(12)], np.c_[segs[:, 2:], np.ones(12)]))
    v = R.weighted_lsq_vp(lines, np.ones(12))
    assert M.direction_angles_deg(v, vp)[0, 0] == pytest.approx(0.0, abs=1e-6)
    # the official closed form weighs: lines through another point with zero weight do not move it
    other = segments_through(camera.unit(np.array([2.0, 0.1, 1.0])), 12, rng, noise_deg=0.0)
    both = np.concatenate([segs, other])
    lines2 = camera.unit(np.cross(np.c_[both[:, :2], np.ones(24)], np.c_[both[:, 2:], np.ones(24)]))
    v2 = R.weighted_lsq_vp(lines2, np.r_[np.ones(12), np.zeros(12)])
    assert M.direction_angles_deg(v2, vp)[0, 0] == pytest.approx(0.0, abs=1e-6)


def test_zenith_and_horizontal_vps_recovered_despite_outliers(scene):
    r = scene.run()
    assert r.zenith_refined and r.horizon_refined and r.refined and not r.messages
    net_err = scene.zenith_error_deg(scene.net.zenith_vp)
    assert net_err > 4.0 and scene.zenith_error_deg(r.zenith_vp) < 0.2
    assert r.zenith_change_deg == pytest.approx(net_err, abs=0.2)
    # the 30 true vertical lines are the zenith's inliers; the outliers (rows 95-114) mostly not
    assert r.zenith_inliers[:30].sum() >= 28 and r.zenith_inliers[30:95].sum() == 0 and r.zenith_inliers[95:].sum() <= 2
    assert len(r.horizontal_vps) == 2
    err = M.direction_angles_deg(r.horizontal_vps @ scene.kinv().T, scene.hvps @ scene.kinv().T)
    assert sorted(err.min(axis=1)) == pytest.approx([0, 0], abs=0.5)
    assert (r.horizontal_assignment[30:70] == r.horizontal_assignment[30]).mean() > 0.9
    assert M.horizon_errors(r.horizon, scene.geo.horizon, W, H)[0] < 0.004
    assert M.horizon_errors(scene.net.horizon, scene.geo.horizon, W, H)[0] > 0.08


def test_robust_reweighting_beats_the_plain_weighted_least_squares(scene):
    from ctrlc_core.classical import segment_forms

    forms, _ = segment_forms(scene.segments)
    sel = scene.pv >= 0.5
    w = scene.pv * forms.w
    plain = R.weighted_lsq_vp(forms.a[sel], w[sel])
    robust = R.robust_vp(forms.a[sel], forms.b[sel], w[sel], scene.net.zenith_vp)
    assert scene.zenith_error_deg(plain) > 1.0 > 0.2 > scene.zenith_error_deg(robust)


@pytest.mark.parametrize("mode", ["fused", "vps", "polar"])
def test_every_horizon_mode_is_close_with_the_true_fov(scene, mode):
    r = scene.run(horizon_mode=mode)
    assert r.horizon_refined
    assert M.horizon_errors(r.horizon, scene.geo.horizon, W, H)[0] < 0.004


def test_polar_horizon_inherits_the_fov_error_and_the_vps_do_not(scene):
    wrong_fov = math.radians(70.0)
    runs = {m: R.refine_lines(scene.segments, scene.pv, scene.ph, scene.net.zenith_vp, scene.net.horizon, wrong_fov,
                              W, H, R.RefineParams(horizon_mode=m, fov_mode="network")) for m in ("polar", "fused")}
    err = {m: M.horizon_errors(r.horizon, scene.geo.horizon, W, H)[0] for m, r in runs.items()}
    # the polar's height is f² z_w / |z_xy| (normalized): by hand, 60° -> 70° moves it by
    f60, f70 = 1 / math.tan(math.radians(30)), 1 / math.tan(math.radians(35))
    z = scene.zenith
    by_hand = abs(f60**2 - f70**2) * z[2] / np.hypot(z[0], z[1]) / 2  # / 2: normalized units per image height
    assert err["polar"] == pytest.approx(by_hand, rel=0.1)
    assert err["fused"] < 0.004 < 0.02 < err["polar"]


def test_fov_from_the_zenith_and_the_horizontal_vps(scene):
    r = R.refine_lines(scene.segments, scene.pv, scene.ph, scene.net.zenith_vp, scene.net.horizon, math.radians(70.0),
                       W, H, R.RefineParams(horizon_mode="polar"))
    assert r.fov_refined and math.degrees(r.vfov) == pytest.approx(60.0, abs=0.5)
    # with the FoV refined, the polar of the zenith is the horizon again
    assert M.horizon_errors(r.horizon, scene.geo.horizon, W, H)[0] < 0.004


@pytest.mark.parametrize("pitch_deg", [12.0, 0.0])
def test_the_horizon_search_finds_a_fov_far_from_the_networks(pitch_deg):
    """The network's FoV is 85°, 25° off. The zenith's orthogonality to the horizontal VPs only
    looks within 15° of it (and at pitch 0, with the zenith at infinity, fixes no focal at all);
    the horizon search finds the FoV where the two horizontal directions are orthogonal."""
    sc = Scene(pitch_deg=pitch_deg)
    runs = {m: R.refine_lines(sc.segments, sc.pv, sc.ph, sc.net.zenith_vp, sc.net.horizon, math.radians(85.0), W, H,
                              R.RefineParams(fov_mode=m)) for m in ("search", "orthogonality")}
    r = runs["search"]
    assert r.fov_refined and r.fov_source == "search" and r.horizon_source == "search"
    assert math.degrees(r.vfov) == pytest.approx(60.0, abs=1.0)
    assert M.horizon_errors(r.horizon, sc.geo.horizon, W, H)[0] < 0.01
    assert r.as_dict()["fov_source"] == "search"
    old = runs["orthogonality"]
    assert old.fov_source == "network" and math.degrees(old.vfov) == pytest.approx(85.0)
    # a prior too narrow to reach the true FoV leaves the search unresolved: orthogonality, then the network's
    narrow = R.refine_lines(sc.segments, sc.pv, sc.ph, sc.net.zenith_vp, sc.net.horizon, math.radians(85.0), W, H,
                            R.RefineParams(fov_search_sigma_log=0.05))
    assert narrow.fov_source == "network" and "the horizon search left the focal unresolved" in narrow.messages[0]


def test_the_horizon_search_reads_every_segment_not_the_horizontal_scores(scene):
    """No line is scored horizontal and the network's FoV is 25° off: the search still finds the
    FoV from the segments, and in both VP horizon modes its polar is the horizon."""
    for mode in ("fused", "vps"):
        r = R.refine_lines(scene.segments, scene.pv, np.zeros(len(scene.ph)), scene.net.zenith_vp, scene.net.horizon,
                           math.radians(85.0), W, H, R.RefineParams(horizon_mode=mode))
        assert len(r.horizontal_vps) == 0 and r.fov_source == "search" and r.horizon_source == "search"
        assert math.degrees(r.vfov) == pytest.approx(60.0, abs=1.0)
        assert M.horizon_errors(r.horizon, scene.geo.horizon, W, H)[0] < 0.01


def test_a_search_horizon_refused_by_the_guard_is_a_failed_search(scene):
    """The search's polar is farther than max_horizon_change from the network's horizon: its FoV is
    not taken either, and the older steps answer (here the orthogonality, then the guard again)."""
    r = scene.run(max_horizon_change=0.01)
    assert r.fov_source == "orthogonality" and not r.horizon_refined and r.horizon_source == "network"
    assert "the horizon search's horizon is" in r.messages[0] and "(> 0.01)" in r.messages[0]
    assert scene.run().fov_source == "search"  # the default guard takes it


def test_the_horizon_search_prior_is_centred_on_the_networks_fov(scene, monkeypatch):
    seen = {}

    def spy(segs, zenith, f_prior, params, width, height):
        seen.update(f_prior=f_prior, sigma=params.horizon_search_sigma_log, zenith=zenith)
        return None

    monkeypatch.setattr(R, "search_focal", spy)
    r = R.refine_lines(scene.segments, scene.pv, scene.ph, scene.net.zenith_vp, scene.net.horizon, math.radians(70.0),
                       W, H, R.RefineParams(fov_search_sigma_log=0.4))
    assert seen["f_prior"] == pytest.approx(camera.focal_normalized_from_vfov(math.radians(70.0), W, H))
    assert seen["sigma"] == 0.4 and np.allclose(seen["zenith"], r.zenith_vp)  # the refined zenith
    assert r.fov_source == "orthogonality" and "the horizon search left the focal unresolved" in r.messages[0]


def test_fov_stays_the_networks_when_the_zenith_is_at_infinity():
    # pitch 0: the zenith VP is at infinity, orthogonal to every horizontal VP at any focal
    geo = camera.CameraGeometry.from_degrees(W, H, 0.0, 3.0, 60.0)
    k, r = camera.intrinsics_normalized(geo.focal_n), geo.rotation
    hvps = camera.unit(np.stack([k @ r @ np.array([1.0, 0, 1.0]), k @ r @ np.array([-1.0, 0, 1.0])]))
    vfov, why = R.refine_fov(geo.zenith_vp, hvps, math.radians(68.0), W, H)
    assert vfov == math.radians(68.0) and "unresolved" in why
    assert R.refine_fov(geo.zenith_vp, np.zeros((0, 3)), 1.0, W, H) == (1.0, "no horizontal VP")
    # pitch 15°: resolved, to the true FoV
    geo = camera.CameraGeometry.from_degrees(W, H, 15.0, 3.0, 60.0)
    k, r = camera.intrinsics_normalized(geo.focal_n), geo.rotation
    hvps = camera.unit(np.stack([k @ r @ np.array([1.0, 0, 1.0]), k @ r @ np.array([-1.0, 0, 1.0])]))
    vfov, why = R.refine_fov(geo.zenith_vp, hvps, math.radians(68.0), W, H)
    assert why is None and math.degrees(vfov) == pytest.approx(60.0, abs=0.2)


def test_too_few_vertical_lines_keep_the_networks_zenith(scene):
    pv = np.where(np.arange(len(scene.pv)) < 2, 0.9, 0.1)  # two lines scored vertical
    r = R.refine_lines(scene.segments, pv, scene.ph, scene.net.zenith_vp, scene.net.horizon, scene.geo.vfov, W, H)
    assert not r.zenith_refined and np.allclose(r.zenith_vp, camera.unit(scene.net.zenith_vp))
    assert "2 lines scored vertical" in r.messages[0]
    assert np.isnan(r.zenith_change_deg)


def test_weak_support_and_large_moves_fall_back(scene):
    r = scene.run(min_zenith_support=100.0)
    assert not r.zenith_refined and "weak vertical support" in r.messages[0]
    r = scene.run(max_zenith_change_deg=2.0)  # the network is ~5.6° off: the fix is refused
    assert not r.zenith_refined and "from the network's" in r.messages[0]
    r = scene.run(max_horizon_change=0.01)
    assert not r.horizon_refined and np.allclose(r.horizon, camera.unit(scene.net.horizon))


def _without_horizontal_scores(scene, **kw):
    """No line scored horizontal, and the FoV from orthogonality (the horizon search, which reads
    every segment, would find the horizontal pair): the cases where the VPs give no horizon."""
    return R.refine_lines(scene.segments, scene.pv, np.zeros(len(scene.ph)), scene.net.zenith_vp, scene.net.horizon,
                          scene.geo.vfov, W, H, R.RefineParams(**{"fov_mode": "orthogonality", **kw}))


def test_no_horizontal_lines_give_the_refined_zeniths_polar(scene):
    """No horizontal VP: the horizon follows the refined zenith at the FoV, so it lands on the true
    horizon (the scene's FoV is the true one) where the network's horizon head is 4° off."""
    r = _without_horizontal_scores(scene)
    assert r.zenith_refined and r.horizon_refined and len(r.horizontal_vps) == 0 and r.horizon_source == "polar"
    assert M.horizon_errors(r.horizon, scene.geo.horizon, W, H)[0] < 0.01
    assert M.horizon_errors(scene.net.horizon, scene.geo.horizon, W, H)[0] > 0.05
    assert any("polar" in m and "no horizontal VP" in m for m in r.messages)
    assert r.as_dict()["horizon_source"] == "polar"


def test_no_horizontal_lines_keep_the_networks_horizon_when_asked(scene):
    r = _without_horizontal_scores(scene, horizon_fallback="network")
    assert r.zenith_refined and not r.horizon_refined and len(r.horizontal_vps) == 0 and r.horizon_source == "network"
    assert np.allclose(r.horizon, camera.unit(scene.net.horizon)) and "no horizontal VP" in r.messages[-1]
    assert scene.run(horizon_mode="network").horizon_refined is False


def test_without_a_refined_zenith_no_polar_is_tried(scene):
    pv = np.where(np.arange(len(scene.pv)) < 2, 0.9, 0.1)  # two lines scored vertical: the zenith stays
    r = R.refine_lines(scene.segments, pv, np.zeros(len(scene.ph)), scene.net.zenith_vp, scene.net.horizon,
                       scene.geo.vfov, W, H)
    assert not r.zenith_refined and not r.horizon_refined and r.horizon_source == "network"
    assert np.allclose(r.horizon, camera.unit(scene.net.horizon)) and not any("polar" in m for m in r.messages)


@pytest.mark.parametrize("mode", ["fused", "vps"])
def test_a_vp_horizon_refused_by_the_guard_gives_way_to_the_polar(scene, monkeypatch, mode):
    """The VPs' horizon is far off (replaced by a line 0.45 of the height below the centre): the
    guard refuses it, and the refined zenith's polar, within the guard, answers instead."""
    monkeypatch.setattr(R, "horizon_through", lambda *a, **k: camera.unit(np.array([0.0, 1.0, 0.9])))
    r = scene.run(horizon_mode=mode, fov_mode="orthogonality")  # the VPs' horizon, not the search's polar
    assert r.zenith_refined and r.horizon_refined and r.horizon_source == "polar"
    assert M.horizon_errors(r.horizon, scene.geo.horizon, W, H)[0] < 0.01
    assert r.horizon_change == pytest.approx(M.horizon_errors(r.horizon, scene.net.horizon, W, H)[0])
    assert any("polar" in m and "refined horizon" in m for m in r.messages)


def test_the_polar_fallback_obeys_the_guard(scene):
    """A polar farther from the network's horizon than max_horizon_change is refused too."""
    r = _without_horizontal_scores(scene, max_horizon_change=0.01)
    assert r.zenith_refined and not r.horizon_refined and r.horizon_source == "network"
    assert np.allclose(r.horizon, camera.unit(scene.net.horizon)) and "polar is" in r.messages[-1]


def test_no_segments_at_all_is_a_clean_fallback():
    geo = camera.CameraGeometry.from_degrees(W, H, 3.0, 1.0, 55.0)
    r = R.refine_lines(np.zeros((0, 4)), np.zeros(0), np.zeros(0), geo.zenith_vp, geo.horizon, geo.vfov, W, H)
    assert not r.refined and len(r.zenith_inliers) == 0
    with pytest.raises(ValueError):
        R.refine_lines(np.zeros((3, 4)), np.zeros(2), np.zeros(3), geo.zenith_vp, geo.horizon, geo.vfov, W, H)
    with pytest.raises(ValueError):
        R.RefineParams(horizon_mode="magic")
    with pytest.raises(ValueError):
        R.RefineParams(fov_mode="magic")
    with pytest.raises(ValueError):
        R.RefineParams(horizon_fallback="magic")
    for bad in (0.0, -1.0, float("nan"), None):
        with pytest.raises(ValueError):
            R.RefineParams(fov_search_sigma_log=bad)


def _network_calibration(scene):
    s = camera.normalization_scale(W, H)
    segs_px = (scene.segments.reshape(-1, 2, 2) / s + np.array([W / 2, H / 2])).reshape(-1, 4)
    return calibration_from_geometry(scene.net.zenith_vp, scene.net.horizon, scene.geo.vfov, W, H,
                                     segments_px=segs_px, vline_scores=scene.pv, hline_scores=scene.ph,
                                     vline_labels=(scene.pv > 0.5).astype(np.int8), hline_labels=(scene.ph > 0.5).astype(np.int8),
                                     method="network", image="x.png", extras={"num_line_slots": 115})


def test_a_known_focal_is_the_refinements_fov(scene):
    """The network's FoV is 15° off and no line is scored horizontal; the true FoV is given. The
    refinement runs at it, so the refined zenith's polar is the true horizon; refining at the
    network's FoV and swapping the FoV afterwards (the order before) leaves the horizon off."""
    from ctrlc_core.calibration import KnownFocal, with_known_focal
    from ctrlc_core.network_calibrator import refined_with_focal

    cal = _network_calibration(scene)
    cal = calibration_from_geometry(cal.zenith_vp, cal.horizon, math.radians(75.0), W, H, segments_px=cal.segments_px,
                                    vline_scores=cal.vline_scores, hline_scores=np.zeros(len(cal.hline_scores)),
                                    vline_labels=cal.vline_labels, hline_labels=np.zeros(len(cal.hline_scores), np.int8),
                                    method="network", image="x.png")
    given = refined_with_focal(cal, R.DEFAULT_REFINE, KnownFocal(vfov_deg=60.0))
    assert given.focal_source == "given" and given.vfov_deg == pytest.approx(60.0) and given.refined
    assert given.extras["refinement"]["horizon_source"] == "polar"
    assert given.extras["refinement"]["vfov_deg"] == pytest.approx(60.0)
    assert M.horizon_errors(given.horizon, scene.geo.horizon, W, H)[0] < 0.01
    before = with_known_focal(R.refine_calibration(cal, R.RefineParams(fov_mode="orthogonality")),
                              camera.focal_px_from_vfov(math.radians(60.0), H), "given")
    assert before.refined and M.horizon_errors(before.horizon, scene.geo.horizon, W, H)[0] > 0.02
    assert refined_with_focal(cal, None, None) is cal


def test_refine_calibration_reports_the_refined_camera(scene):
    cal = _network_calibration(scene)
    ref = R.refine_calibration(cal)
    assert ref.refined and not cal.refined and ref.method == "network" and ref.extras["num_line_slots"] == 115
    assert ref.pitch_deg == pytest.approx(12.0, abs=0.3) and ref.roll_deg == pytest.approx(-6.0, abs=0.3)
    assert cal.pitch_deg == pytest.approx(16.0, abs=1e-6)
    assert ref.vfov_deg == pytest.approx(60.0, abs=0.5) and ref.extras["refinement"]["fov_refined"]
    # the refined zenith and horizon are fitted to the same lines: they agree
    assert ref.extras["zenith_horizon_angle_deg"] < 0.5
    d = ref.to_json_dict()
    assert d["refined"] is True and d["refinement"]["zenith_refined"] is True and len(d["refinement"]["horizontal_vps"]) == 2
    json.dumps(d, allow_nan=False)
    assert cal.to_json_dict()["refined"] is False


def test_refine_calibration_fallback_is_the_network_answer(scene):
    cal = _network_calibration(scene)
    ref = R.refine_calibration(cal, R.RefineParams(min_score=0.99))  # no line is scored that high
    assert not ref.refined and ref.to_json_dict()["refined"] is False
    assert ref.pitch_deg == pytest.approx(cal.pitch_deg, abs=1e-9) and np.allclose(ref.horizon_px, cal.horizon_px)
    messages = ref.extras["refinement"]["messages"]
    assert len(messages) == 3  # zenith, FoV and horizon: each says why
    assert "no horizon search: the zenith was not refined" in messages[1]


def test_the_confidence_rises_where_the_refinement_resolved_the_focal(scene):
    """The network's confidence carries the regressed focal's factor (0.5); a focal the segments
    fixed (the horizon search) carries the classical estimator's factor for it (0.75)."""
    from ctrlc_core.classical.result import PRIOR_FOCAL_FACTOR, SEARCH_FOCAL_FACTOR

    cal = _network_calibration(scene)
    cal.confidence = 0.4
    ref = R.refine_calibration(cal)
    assert ref.extras["refinement"]["fov_source"] == "search"
    assert ref.confidence == pytest.approx(0.4 * SEARCH_FOCAL_FACTOR / PRIOR_FOCAL_FACTOR) and cal.confidence == 0.4
    kept = R.refine_calibration(cal, R.RefineParams(fov_mode="network"))
    assert kept.extras["refinement"]["fov_source"] == "network" and kept.confidence == 0.4
    assert R.refine_calibration(_network_calibration(scene)).confidence is None
    given = _network_calibration(scene)
    given.confidence, given.focal_source = 0.4, "given"  # already carries the known focal's factor
    ref = R.refine_calibration(given)
    assert ref.confidence == 0.4 and ref.focal_source == "given" and ref.vfov_deg == pytest.approx(given.vfov_deg)


def test_refine_calibration_keeps_a_known_focal(scene):
    """Called on a calibration that carries a known focal (45°, the scene's is 60°), the
    refinement runs at it instead of searching a FoV of its own, and says so."""
    from ctrlc_core.calibration import with_known_focal

    cal = with_known_focal(_network_calibration(scene), camera.focal_px_from_vfov(math.radians(45.0), H), "given")
    ref = R.refine_calibration(cal)
    assert ref.focal_source == "given" and ref.vfov_deg == pytest.approx(45.0)
    assert ref.extras["refinement"]["fov_source"] == "given" and "FoV: the given focal" in ref.extras["refinement"]["messages"]
    free = R.refine_calibration(_network_calibration(scene))  # the same without a known focal finds 60°
    assert free.extras["refinement"]["fov_source"] == "search" and free.vfov_deg == pytest.approx(60.0, abs=1.0)
