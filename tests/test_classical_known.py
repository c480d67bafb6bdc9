"""The classical estimator with a known focal, the VP covariance, the non-orthogonal horizon-only
fallback and the confidence score, on exact line scenes (helpers shared with test_classical)."""

import numpy as np
import pytest

from ctrlc_core import camera
from ctrlc_core import classical as C
from ctrlc_core import metrics as M
from ctrlc_core.classical.consistency import refine_vp, segment_forms, tangent_basis, vp_covariance
from ctrlc_core.classical.result import confidence_from_evidence

from test_classical import H, W, angle_deg, lineset_from_normalized, manhattan_vps, scene, segments_towards


@pytest.mark.parametrize("pitch,roll,vfov,yaw", [(8, -5, 55, 35), (-25, 15, 45, 60)])
def test_known_focal_is_kept_and_only_the_rotation_is_solved(pitch, roll, vfov, yaw):
    cam, z, hvps, ls, _ = scene(pitch, roll, vfov, yaw)
    est = C.estimate_from_lines(ls, seed=0, focal_px=cam.focal_px)
    assert est.status == C.OK and est.evidence["focal_source"] == "given"
    assert est.focal_px == pytest.approx(cam.focal_px, rel=1e-12)
    assert np.degrees(abs(est.vfov - cam.vfov)) < 1e-9
    assert np.degrees(abs(est.pitch - cam.pitch)) < 0.3 and np.degrees(abs(est.roll - cam.roll)) < 0.3
    assert M.horizon_errors(est.horizon, cam.horizon, W, H)[0] < 0.003


def test_known_focal_resolves_a_view_whose_focal_the_lines_cannot_fix():
    # zenith and one horizontal family only, the family's VP at infinity: no orthogonality fixes f
    cam, z, hvps, ls, _ = scene(18.0, 6.0, 50.0, 0.0, n=(60, 50, 0), clutter=10)
    free = C.estimate_from_lines(ls, seed=0)
    known = C.estimate_from_lines(ls, seed=0, focal_px=cam.focal_px)
    assert free.status == C.FOCAL_UNRESOLVED and known.status == C.OK
    up_true = camera.up_from_pitch_roll(cam.pitch, cam.roll)
    assert M.up_direction_errors_deg(known.up, up_true)[0] < 0.3
    assert M.horizon_errors(known.horizon, cam.horizon, W, H)[0] < 0.005
    # with the prior's 60° instead of the true 50°, the pitch of an 18° view is off by degrees
    assert np.degrees(abs(free.pitch - cam.pitch)) > 1.0


def test_known_focal_rejects_nonsense():
    *_, ls, _ = scene()
    for bad in (0.0, -5.0, float("nan"), float("inf")):
        with pytest.raises(ValueError):
            C.estimate_from_lines(ls, focal_px=bad)


def test_vp_covariance_matches_monte_carlo_and_flags_collinear_support():
    rng = np.random.default_rng(0)
    v = camera.unit(np.array([0.3, -2.5, 1.0]))
    base = segments_towards(v, 12, rng, 0.0, length=(0.2, 0.5))
    sigma = 0.004  # endpoint noise, normalized units
    forms, _ = segment_forms(base)
    predicted = vp_covariance(forms, np.ones(len(base), bool), v, sigma)
    t = tangent_basis(v)
    draws = []
    for _ in range(400):
        noisy = base + rng.normal(0.0, sigma, base.shape)
        f, _ = segment_forms(noisy)
        draws.append(t.T @ refine_vp(f.a, f.b, f.w ** 2, v, iters=5))
    empirical = np.cov(np.array(draws).T)
    pred_t = t.T @ predicted @ t
    # the same ellipse within Monte-Carlo and linearization error (the χ² rescaling can only
    # enlarge the prediction, by up to the sampling spread of the residuals)
    ratio = np.linalg.eigvalsh(np.linalg.solve(empirical, pred_t))
    assert 0.6 < ratio.min() and ratio.max() < 1.8
    # fragments of ONE line: the VP is fixed across the line, not along it
    p0 = np.array([-0.8, 0.1])
    d = camera.unit(np.array([1.0, 0.15]))
    frags = np.array([np.concatenate([p0 + s * d, p0 + (s + 0.2) * d]) for s in (0.0, 0.3, 0.6, 0.9, 1.2)])
    fv, _ = segment_forms(frags)
    on_line = camera.unit(np.array([*(p0 + 5.0 * d), 1.0]))
    cov = vp_covariance(fv, np.ones(5, bool), on_line, sigma)
    assert np.linalg.eigvalsh(cov)[-1] > 1e4 * np.linalg.eigvalsh(predicted)[-1]


def test_horizon_only_fallback_takes_two_horizontal_vps_that_are_not_orthogonal():
    # no verticals; two horizontal families 60° apart in azimuth (ridges, shores): both VPs lie on
    # the horizon though no focal makes them orthogonal
    cam = camera.CameraGeometry.from_degrees(W, H, -10.0, 7.0, 55.0)
    rot = camera.rotation_world_to_camera(cam.pitch, cam.roll, np.radians(25.0))
    k_n = camera.intrinsics_normalized(cam.focal_n)
    a = np.radians(60.0)
    dirs = [np.array([1.0, 0.0, 0.0]), np.array([np.cos(a), 0.0, np.sin(a)])]
    vps = [camera.unit(k_n @ (rot @ d)) for d in dirs]
    assert abs(dirs[0] @ dirs[1]) > 0.4  # not orthogonal
    rng = np.random.default_rng(3)
    segs = np.concatenate([segments_towards(vps[0], 60, rng, 0.2), segments_towards(vps[1], 50, rng, 0.2)])
    for focal in (None, cam.focal_px):
        est = C.estimate_from_lines(lineset_from_normalized(segs), seed=0, focal_px=focal)
        assert est.status == C.NO_VERTICAL_SUPPORT and len(est.horizontal_vps) == 2
        assert M.horizon_errors(est.horizon, cam.horizon, W, H)[0] < 0.005
        assert np.degrees(abs(est.roll - cam.roll)) < 0.5


def test_confidence_is_in_range_and_ranks_support():
    strong = C.estimate_from_lines(scene(n=(60, 50, 40), clutter=20)[3], seed=0)
    weak = C.estimate_from_lines(scene(n=(8, 6, 0), clutter=20, seed=1)[3], seed=0)
    assert 0.0 <= weak.confidence < strong.confidence <= 1.0
    assert strong.as_dict()["confidence"] == strong.confidence
    # by hand from the documented formula
    ev = dict(zenith_length=2.0, horizontal_length=[1.0, 1.0], horizontal_lines=[5, 5], focal_source="manhattan")
    assert confidence_from_evidence(C.OK, ev) == pytest.approx((1 - np.exp(-1)) * (0.5 + 0.5 * (1 - np.exp(-1))))
    assert confidence_from_evidence(C.FOCAL_UNRESOLVED, {**ev, "focal_source": "prior"}) == pytest.approx(
        0.5 * confidence_from_evidence(C.OK, ev))
    assert confidence_from_evidence(C.TOO_FEW_LINES, ev) == 0.0
    assert confidence_from_evidence(C.NO_VERTICAL_SUPPORT, {**ev, "horizontal_length": []}) == 0.0
