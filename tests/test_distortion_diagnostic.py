"""bench/diagnose_distortion.py: on exact Manhattan line scenes with a known division-model
distortion, the row-split test sees the bowing and the self-calibration recovers λ; without
distortion every row group gives the true pitch and λ stays at zero."""

import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "bench"))
import diagnose_distortion as D  # noqa: E402
from test_classical import W, H, lineset_from_normalized, scene  # noqa: E402

from ctrlc_core import camera  # noqa: E402
from ctrlc_core import classical as C  # noqa: E402


def distort_division(segments: np.ndarray, lam: float) -> np.ndarray:
    """Inverse of ``undistort_division``: the distorted p_d with p_d / (1 + λ|p_d|²) = p_u."""
    out = np.array(segments, dtype=np.float64)
    for k in (0, 2):
        p = out[:, k:k + 2]
        r_u = np.linalg.norm(p, axis=1, keepdims=True)
        r_d = (1.0 - np.sqrt(1.0 - 4.0 * lam * r_u ** 2)) / (2.0 * lam * np.maximum(r_u, 1e-12))
        out[:, k:k + 2] = p * (r_d / np.maximum(r_u, 1e-12))
    return out


def distorted_scene(lam: float, seed: int = 0, pitch: float = 10.0):
    # Fragments of a real photo are short: segments of 0.1-0.3 (24-72 px at 480 px).
    _, _, _, ls, _ = scene(pitch=pitch, roll=3.0, vfov=55.0, yaw=30.0, n=(90, 60, 60), clutter=0, jitter=0.0, seed=seed)
    segs = camera.pixels_to_normalized(ls.segments_px.reshape(-1, 2), W, H).reshape(-1, 4)
    return lineset_from_normalized(distort_division(segs, lam) if lam else segs)


def test_distort_and_undistort_are_inverse():
    rng = np.random.default_rng(0)
    segs = rng.uniform(-1.3, 1.3, (50, 4))
    for lam in (-0.02, -0.006, 0.01):
        np.testing.assert_allclose(D.undistort_division(distort_division(segs, lam), lam), segs, atol=1e-12)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_self_calibration_recovers_barrel_distortion_and_finds_none_without(seed):
    # -0.006 and -0.008 lie between grid points (step 0.0025): only the parabolic step gets within 1e-4.
    for lam_true in (-0.008, -0.006, 0.0):
        ls = distorted_scene(lam_true, seed)
        est = C.estimate_from_lines(ls, seed=0)
        assert est.status == "ok"
        assert abs(D.self_calibrated_lambda(ls, est) - lam_true) < 1e-4


def test_row_split_sees_the_bowing_of_vertical_lines():
    pitch_deg = 10.0
    straight = distorted_scene(0.0, pitch=pitch_deg)
    rows = D.zenith_row_pitches_deg(straight, C.estimate_from_lines(straight, seed=0))
    assert [rows[k] for k in ("top", "middle", "bottom")] == pytest.approx([pitch_deg] * 3, abs=0.1)
    bowed = distorted_scene(-0.008, pitch=pitch_deg)
    rows = D.zenith_row_pitches_deg(bowed, C.estimate_from_lines(bowed, seed=0))
    assert rows["top"] - rows["bottom"] > 1.0  # barrel: upper fragments lean in at the top, as on York Urban
