"""Do the York Urban photos carry lens distortion that biases the classical estimator? A diagnostic.

    .venv/bin/python bench/diagnose_distortion.py [--views 1] [--seed 0] [--no-panoramas]

No ground truth is used to measure the distortion; it is used only to score the effect (step 3).

1. Straightness test. The zenith segments of each classical estimate are split by the midpoint
   row (normalized y < -0.2: top, |y| <= 0.2: middle, > 0.2: bottom) and the zenith VP refitted
   to each group (``classical.refine_vp``). Under a pinhole camera every group meets at the same
   VP; under barrel distortion vertical lines bow outwards, their upper fragments lean in at the
   top and the lower ones at the bottom, so the top group gives a larger pitch than the bottom.
   Reported: the median over images of pitch(top) - pitch(bottom), using the estimate's own
   focal and the image centre (the difference hardly depends on K).
2. Self-calibration. Per image, the one-parameter division model p_u = p_d / (1 + λ|p_d|²)
   (``camera.py`` normalized coordinates: r = 1 at half the short side) whose undistorted
   segments best fit their VPs: the length²-weighted sin²θ (capped at 3°) of the assigned
   segments, each VP refitted, minimised over a λ grid with a parabolic step.
3. Effect (``ctrlc_core.evaluate``; the only use of ground truth). Each set evaluated with its
   segments undistorted by λ = 0 (the default estimator) and by each image's own λ of step 2;
   York Urban also by the median λ of step 2 over its images (a self-calibration of the one
   camera that took them all).

The panorama crops (``eval_classical.panorama_records``, remapped from equirectangular images,
hence distortion-free) are the control: there step 1 should give ~0 and step 2 λ ~ 0.
"""

from __future__ import annotations

import argparse
import datetime
import sys
import time
from pathlib import Path

import numpy as np
from tqdm import tqdm

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import machine, shared_data_dir  # noqa: E402
from eval_classical import panorama_records  # noqa: E402

from ctrlc_core import camera  # noqa: E402
from ctrlc_core import classical as C  # noqa: E402
from ctrlc_core import evaluate as E  # noqa: E402
from ctrlc_core import lines as L  # noqa: E402
from ctrlc_core.data.formats import read_york_urban_csv  # noqa: E402

LAMBDA_GRID = np.linspace(-0.03, 0.03, 25)
COST_CAP_SIN2 = np.sin(np.radians(3.0)) ** 2
ROW_SPLIT = 0.2


def undistort_division(segments: np.ndarray, lam: float) -> np.ndarray:
    """(N, 4) normalized segment endpoints -> the same undistorted by p / (1 + λ|p|²)."""
    out = np.array(segments, dtype=np.float64)
    for k in (0, 2):
        p = out[:, k:k + 2]
        out[:, k:k + 2] = p / (1.0 + lam * (p * p).sum(axis=1, keepdims=True))
    return out


def with_segments(lineset: L.LineSet, segments: np.ndarray) -> L.LineSet:
    return L.LineSet(lineset.segments_px, segments, L.segments_to_lines(segments), L.segment_lengths(segments),
                     lineset.width, lineset.height)


def zenith_row_pitches_deg(lineset: L.LineSet, est: C.Estimate) -> dict:
    """{"top" | "middle" | "bottom": pitch in degrees of the zenith refitted to that row group} (NaN if < 4 segments)."""
    forms, valid = C._segment_forms(lineset.segments)
    on_zenith = est.assignment[valid] == 0
    mid_y = 0.5 * (lineset.segments[valid, 1] + lineset.segments[valid, 3])
    k_inv = np.linalg.inv(camera.intrinsics_normalized(float(camera.focal_normalized_from_vfov(est.vfov, lineset.width, lineset.height))))
    out = {}
    for name, rows in (("top", mid_y < -ROW_SPLIT), ("middle", np.abs(mid_y) <= ROW_SPLIT), ("bottom", mid_y > ROW_SPLIT)):
        sel = on_zenith & rows
        if sel.sum() < 4:
            out[name] = float("nan")
            continue
        v = C.refine_vp(forms.a[sel], forms.b[sel], forms.w[sel] ** 2, est.zenith_vp)
        up = camera.unit(k_inv @ v)
        up = up if up[1] < 0 else -up
        out[name] = float(np.degrees(camera.pitch_roll_from_up(up)[0]))
    return out


def vp_fit_cost(lineset: L.LineSet, est: C.Estimate, lam: float) -> float:
    """Σ length² min(sin²θ, cap) of the assigned segments after undistortion, each VP refitted, / Σ length²."""
    forms, valid = C._segment_forms(undistort_division(lineset.segments, lam))
    assigned = est.assignment[valid]
    vps = np.vstack([est.zenith_vp[None], est.horizontal_vps])
    total, weight = 0.0, 0.0
    for j, v in enumerate(vps):
        sel = assigned == j
        if sel.sum() < 3:
            continue
        w = forms.w[sel] ** 2
        refit = C.refine_vp(forms.a[sel], forms.b[sel], w, v)
        s2 = C.consistency_sin2(forms.a[sel], forms.b[sel], refit[None])[:, 0]
        total += float((w * np.minimum(s2, COST_CAP_SIN2)).sum())
        weight += float(w.sum())
    return total / weight if weight > 0 else float("nan")


def self_calibrated_lambda(lineset: L.LineSet, est: C.Estimate) -> float:
    """Step 2 for one image; NaN unless the estimate resolved its focal (status "ok")."""
    if est.status != "ok":
        return float("nan")
    cost = np.array([vp_fit_cost(lineset, est, lam) for lam in LAMBDA_GRID])
    i = int(np.nanargmin(cost))
    lam = float(LAMBDA_GRID[i])
    if 0 < i < len(LAMBDA_GRID) - 1:
        curv = cost[i - 1] - 2 * cost[i] + cost[i + 1]
        if curv > 0:
            lam += 0.5 * (cost[i - 1] - cost[i + 1]) / curv * float(LAMBDA_GRID[1] - LAMBDA_GRID[0])
    return lam


def diagnose(name: str, records: list, grays: list, seed: int) -> dict:
    diffs, lams, linesets = [], [], []
    for gray in tqdm(grays, desc=name, leave=False):
        ls = L.extract_lines(gray)
        est = C.estimate_from_lines(ls, seed=seed)
        rows = zenith_row_pitches_deg(ls, est)
        diffs.append(rows["top"] - rows["bottom"])
        lams.append(self_calibrated_lambda(ls, est))
        linesets.append(ls)
    return dict(name=name, diff=np.array(diffs), lam=np.array(lams), linesets=linesets, records=records)


def quartiles(x: np.ndarray) -> str:
    x = x[np.isfinite(x)]
    q = np.percentile(x, [25, 50, 75]) if len(x) else [np.nan] * 3
    return f"{q[1]:+.4f} [{q[0]:+.4f}, {q[2]:+.4f}] (n {len(x)})"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--views", type=int, default=1, help="crops per panorama (the control)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--no-panoramas", action="store_true")
    args = parser.parse_args()

    sets = []
    gt = shared_data_dir() / "yud_train" / "gt.csv"
    if not gt.exists():
        sys.exit(f"York Urban data not found at {gt}")
    yud = E.records_from_york_urban(read_york_urban_csv(gt))
    sets.append(diagnose("York Urban train", yud, [L.to_gray_u8(r.load_image()) for r in yud], args.seed))
    pano_dir = shared_data_dir() / "panoramas"
    if not args.no_panoramas and (pano_dir / "MANIFEST.tsv").exists():
        crops = [r for group in panorama_records(pano_dir, args.views, args.seed).values() for r in group]
        sets.append(diagnose("panorama crops (control)", crops, [L.to_gray_u8(r.image) for r in crops], args.seed))

    print(f"lens-distortion diagnostic of the classical estimator (seed {args.seed}); {datetime.datetime.now():%Y-%m-%d %H:%M}")
    print(f"machine: {machine()}")
    print()
    print("| images | pitch(top) - pitch(bottom) °, median [IQR] | self-calibrated λ, median [IQR] |")
    print("|---|---|---|")
    for s in sets:
        print(f"| {s['name']} | {quartiles(s['diff'])} | {quartiles(s['lam'])} |")
    print()
    lam_yud = float(np.nanmedian(sets[0]["lam"]))
    header = E.TABLE_HEADER.replace("| method |", "| images, segments undistorted by |")
    print(header.replace("ms / image (median)", "ms / image (median, estimate_from_lines only)"))
    for s in sets:
        choices = [("λ = 0 (the default estimator)", np.zeros(len(s["lam"]))),
                   ("each image's own λ (0 where NaN)", np.nan_to_num(s["lam"]))]
        if s is sets[0]:
            choices.append((f"λ = {lam_yud:+.4f}, the York Urban median", np.full(len(s["lam"]), lam_yud)))
        for label, lams in choices:
            preds, times = [], []
            for ls, lam in zip(s["linesets"], lams):
                undistorted = with_segments(ls, undistort_division(ls.segments, lam))
                t0 = time.perf_counter()
                preds.append(C.estimate_from_lines(undistorted, seed=args.seed))
                times.append(time.perf_counter() - t0)
            print(E.format_summary(f"{s['name']}: {label}", E.evaluate_predictions(preds, s["records"], times).summary))

if __name__ == "__main__":
    main()
