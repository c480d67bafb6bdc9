"""Do the York Urban photos carry lens distortion that biases the classical estimator? A diagnostic.

    .venv/bin/python bench/diagnose_distortion.py [--views 1] [--seed 0] [--no-panoramas] [--extended]

No ground truth is used to measure the distortion; it is used only to score the effect (step 3).

1. Straightness test. The zenith segments of each classical estimate are split by the midpoint
   row (normalized y < -0.2: top, |y| <= 0.2: middle, > 0.2: bottom) and the zenith VP refitted
   to each group (``classical.refine_vp``). Under a pinhole camera every group meets at the same
   VP; under barrel distortion vertical lines bow outwards, their upper fragments lean in at the
   top and the lower ones at the bottom, so the top group gives a larger pitch than the bottom.
   Reported: the median over images of pitch(top) - pitch(bottom), using the estimate's own
   focal and the image centre. The difference scales with the focal used (a shorter focal
   shrinks it), so it is a sign test and an order of magnitude, not a calibration.
2. Self-calibration. Per image, the one-parameter division model p_u = p_d / (1 + λ|p_d|²)
   (``camera.py`` normalized coordinates: r = 1 at half the short side) whose undistorted
   segments best fit their VPs: the length²-weighted sin²θ (capped at 3°) of the assigned
   segments, each VP refitted, minimised over a λ grid with a parabolic step.
3. Effect (``ctrlc_core.evaluate``; the only use of ground truth). Each set evaluated with its
   segments undistorted by λ = 0 (the default estimator) and by each image's own λ of step 2;
   York Urban also by the median λ of step 2 over its images (a self-calibration of the one
   camera that took them all), with a paired bootstrap of the AUC change and the change on the
   images that were worst at λ = 0.

``--extended`` adds the York Urban variants quoted in docs/CLASSICAL.md: per-image λ applied only
where it lowers the fit cost enough; a grid of fixed λ; radial k1 about the TRUE principal point
with the TRUE focal (an oracle); estimator parameters on top of the median λ; the worst images'
horizon offset and tilt; and the GT directions reprojected with other focals (segment support of
the GT VPs, and our AUC against those horizons).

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
from ctrlc_core import report  # noqa: E402
from ctrlc_core import lines as L  # noqa: E402
from ctrlc_core import metrics as M  # noqa: E402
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


def undistort_radial_px(segments_px: np.ndarray, k_px: np.ndarray, k1: float) -> np.ndarray:
    """(N, 4) pixel endpoints -> undistorted by p (1 + k1|p|²), p = K⁻¹x in focal units about K's principal point."""
    f, c = k_px[0, 0], k_px[:2, 2]
    out = np.array(segments_px, dtype=np.float64)
    for k in (0, 2):
        p = (out[:, k:k + 2] - c) / f
        out[:, k:k + 2] = c + f * p * (1.0 + k1 * (p * p).sum(axis=1, keepdims=True))
    return out


def with_segments(lineset: L.LineSet, segments: np.ndarray) -> L.LineSet:
    return L.LineSet(lineset.segments_px, segments, L.segments_to_lines(segments), L.segment_lengths(segments),
                     lineset.width, lineset.height)


def zenith_row_pitches_deg(lineset: L.LineSet, est: C.Estimate) -> dict:
    """{"top" | "middle" | "bottom": pitch in degrees of the zenith refitted to that row group} (NaN if < 4 segments)."""
    forms, valid = C.segment_forms(lineset.segments)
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
    forms, valid = C.segment_forms(undistort_division(lineset.segments, lam))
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
    return self_calibration(lineset, est)[0]


def self_calibration(lineset: L.LineSet, est: C.Estimate) -> tuple[float, float]:
    """(λ, fit cost at λ = 0 / fit cost at the best grid λ); (NaN, NaN) unless status "ok"."""
    if est.status != "ok":
        return float("nan"), float("nan")
    cost = np.array([vp_fit_cost(lineset, est, lam) for lam in LAMBDA_GRID])
    i = int(np.nanargmin(cost))
    lam = float(LAMBDA_GRID[i])
    if 0 < i < len(LAMBDA_GRID) - 1:
        curv = cost[i - 1] - 2 * cost[i] + cost[i + 1]
        if curv > 0:
            lam += 0.5 * (cost[i - 1] - cost[i + 1]) / curv * float(LAMBDA_GRID[1] - LAMBDA_GRID[0])
    return lam, float(cost[int(np.argmin(np.abs(LAMBDA_GRID)))] / cost[i])


def diagnose(name: str, records: list, grays: list, seed: int) -> dict:
    diffs, lams, gains, linesets = [], [], [], []
    for gray in tqdm(grays, desc=name, leave=False):
        ls = L.extract_lines(gray)
        est = C.estimate_from_lines(ls, seed=seed)
        rows = zenith_row_pitches_deg(ls, est)
        diffs.append(rows["top"] - rows["bottom"])
        lam, gain = self_calibration(ls, est)
        lams.append(lam)
        gains.append(gain)
        linesets.append(ls)
    return dict(name=name, diff=np.array(diffs), lam=np.array(lams), gain=np.array(gains), linesets=linesets, records=records)


def evaluate_undistorted(s: dict, lams: np.ndarray, seed: int, params: C.ClassicalParams = C.DEFAULT_PARAMS):
    """Estimate on each image's segments undistorted by its λ -> (EvalResult, predictions)."""
    preds, times = [], []
    for ls, lam in zip(s["linesets"], lams):
        undistorted = with_segments(ls, undistort_division(ls.segments, lam))
        t0 = time.perf_counter()
        preds.append(C.estimate_from_lines(undistorted, seed=seed, params=params))
        times.append(time.perf_counter() - t0)
    return E.evaluate_predictions(preds, s["records"], times), preds


def quartiles(x: np.ndarray) -> str:
    x = x[np.isfinite(x)]
    q = np.percentile(x, [25, 50, 75]) if len(x) else [np.nan] * 3
    return f"{q[1]:+.4f} [{q[0]:+.4f}, {q[2]:+.4f}] (n {len(x)})"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--views", type=int, default=1, help="crops per panorama (the control)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--no-panoramas", action="store_true")
    parser.add_argument("--extended", action="store_true", help="also the York Urban variants of docs/CLASSICAL.md")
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
    header = report.TABLE_HEADER.replace("| method |", "| images, segments undistorted by |")
    print(header.replace("ms / image (median)", "ms / image (median, estimate_from_lines only)"))
    results = {}
    for s in sets:
        choices = [("λ = 0 (the default estimator)", np.zeros(len(s["lam"]))),
                   ("each image's own λ (0 where NaN)", np.nan_to_num(s["lam"]))]
        if s is sets[0]:
            choices.append((f"λ = {lam_yud:+.5f}, the York Urban median", np.full(len(s["lam"]), lam_yud)))
        for label, lams in choices:
            res, _ = evaluate_undistorted(s, lams, args.seed)
            results[(s["name"], label)] = res
            print(report.format_summary(f"{s['name']}: {label}", res.summary))
    print()
    for (name, label), res in results.items():
        lo, hi = res.summary["horizon_auc_interval"]
        print(f"- {name}, {label}: horizon AUC 95% bootstrap interval {lo * 100:.1f}–{hi * 100:.1f}%")
    yud_rows = [res for (name, _), res in results.items() if name == sets[0]["name"]]
    e0, e_med = yud_rows[0].column("horizon_error"), yud_rows[-1].column("horizon_error")
    change, lo, hi = M.horizon_auc_change_interval(e0, e_med)
    print(f"- York Urban, λ = {lam_yud:+.5f} against λ = 0: AUC change {change * 100:+.2f} "
          f"points, paired bootstrap 95% {lo * 100:+.2f} to {hi * 100:+.2f}")
    worst = np.argsort(-e0)[:10]
    rest = np.setdiff1d(np.arange(len(e0)), worst)
    print(f"- York Urban, the 10 worst images at λ = 0: summed horizon error {e0[worst].sum():.3f} -> {e_med[worst].sum():.3f}; "
          f"the other {len(rest)}: {e0[rest].sum():.3f} -> {e_med[rest].sum():.3f}")
    print("  per image (λ = 0 -> median λ): " + ", ".join(
        f"{sets[0]['records'][i].name} {e0[i]:.3f} -> {e_med[i]:.3f}" for i in worst))
    if args.extended:
        print_extended(sets, lam_yud, e0, args.seed)


def print_extended(sets: list, lam_yud: float, e0: np.ndarray, seed: int) -> None:
    yud = sets[0]
    row = lambda label, res: print(report.format_summary(f"York Urban: {label}", res.summary))  # noqa: E731
    print()
    print(report.TABLE_HEADER.replace("| method |", "| York Urban variant |"))
    for s in sets:
        for gate in (1.05, 1.10, 1.20):
            lams = np.where(np.nan_to_num(s["gain"]) >= gate, np.nan_to_num(s["lam"]), 0.0)
            res, _ = evaluate_undistorted(s, lams, seed)
            print(report.format_summary(f"{s['name']}: own λ where the fit cost falls ≥ {(gate - 1) * 100:.0f}%", res.summary))
    for lam in (-0.003, -0.0056, -0.008, -0.01, -0.013):
        row(f"fixed λ = {lam:+.4f}", evaluate_undistorted(yud, np.full(len(yud["lam"]), lam), seed)[0])
    for k1 in (0.06, 0.07, 0.08, 0.12, 0.16, 0.3):
        preds, times = [], []
        for ls, rec in zip(yud["linesets"], yud["records"]):
            k_px = np.linalg.inv(camera.normalization_matrix(rec.width, rec.height)) @ rec.K_n
            undistorted = L.LineSet.from_segments_px(undistort_radial_px(ls.segments_px, k_px, k1), ls.width, ls.height)
            t0 = time.perf_counter()
            preds.append(C.estimate_from_lines(undistorted, seed=seed))
            times.append(time.perf_counter() - t0)
        row(f"radial k1 = {k1} about the true principal point, true focal (oracle)", E.evaluate_predictions(preds, yud["records"], times))
    variants = [dict(manhattan_refine="off"), dict(manhattan_refine="off", horizon_mode="vps"), dict(manhattan_refine="all"),
                dict(refine_power=1.0), dict(inlier_deg=1.0), dict(inlier_deg=2.0), dict(score_deg=1.5), dict(score_deg=3.0),
                dict(zenith_candidates=3), dict(orthogonality_tol_deg=2.0)]
    for kw in variants:
        res, _ = evaluate_undistorted(yud, np.full(len(yud["lam"]), lam_yud), seed, C.DEFAULT_PARAMS.replace(**kw))
        row(f"λ = {lam_yud:+.5f} and {kw}", res)

    print()
    print("Worst York Urban images at λ = 0: horizon offset (mean over the two borders) and tilt (half the difference), / H, ours - GT")
    _, preds = evaluate_undistorted(yud, np.zeros(len(yud["lam"])), seed)
    for i in np.argsort(-e0)[:6]:
        rec = yud["records"][i]
        p = camera.horizon_border_points_px(np.asarray(preds[i].horizon).reshape(1, 3), rec.width, rec.height)[0, :, 1]
        t = camera.horizon_border_points_px(np.asarray(rec.horizon).reshape(1, 3), rec.width, rec.height)[0, :, 1]
        d = (p - t) / rec.height
        print(f"- {rec.name}: error {np.abs(d).max():.3f}, offset {d.mean():+.3f}, tilt {(d[1] - d[0]) / 2:+.3f}, GT pitch {np.degrees(rec.pitch):+.1f}°")

    print()
    print("GT directions reprojected with another focal (same principal point): soft support (1°) of our segments for the three GT VPs, summed over the images, and our AUC (λ = 0) against the reprojected horizons")
    raw = read_york_urban_csv(shared_data_dir() / "yud_train" / "gt.csv")
    forms = [C.segment_forms(ls.segments)[0] for ls in yud["linesets"]]
    sin2_1deg = np.sin(np.radians(1.0)) ** 2
    for focal in (600.0, 674.918, 685.0, 692.0, 700.0, 710.0, 740.0, 770.0, 800.0, 850.0):
        errs, support = [], 0.0
        for r, pred, fo in zip(raw, preds, forms):
            k_n = camera.normalization_matrix(r.width, r.height) @ camera.intrinsics_px(focal, r.width, r.height, r.K[0, 2], r.K[1, 2])
            vps = camera.unit(np.vstack([r.zenith_dir[None], r.horizontal_dirs]) @ k_n.T)
            hor = camera.horizon_from_zenith_vp(vps[0], k_n)
            errs.append(M.horizon_errors(np.asarray(pred.horizon).reshape(1, 3), hor.reshape(1, 3), r.width, r.height)[0])
            support += float((fo.w[:, None] * np.clip(1 - C.consistency_sin2(fo.a, fo.b, vps) / sin2_1deg, 0, None)).sum())
        print(f"- {focal:.1f} px: support {support:.1f}, our horizon AUC {M.horizon_auc(np.array(errs)) * 100:.2f}%")

if __name__ == "__main__":
    main()
