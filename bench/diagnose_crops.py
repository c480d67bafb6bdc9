"""Failure study of the classical estimator on the panorama crops of ``bench/bench_crops.py``.

    PYTHONPATH=. .venv/bin/python bench/diagnose_crops.py [--out /tmp/ctrlc_crop_bench] [--sheet DIR]
        [--crops-per-pano 4] [--seed 0] [--worst 24]

Re-runs the estimator on every crop and puts each crop whose horizon error exceeds 0.05 H (or
whose up error exceeds 5°) into the FIRST stage that the ground truth shows to be wrong:

1. ``no zenith``: status no_vertical_support / too_few_lines (fallback answer);
2. ``zenith from a horizontal family``: our zenith direction (back-projected with the TRUE focal)
   lies within 15° of the true horizontal plane;
3. ``zenith off``: our zenith is more than 5° from the true one otherwise;
4. ``horizontal VP off the horizon``: one of our chosen horizontal VPs is more than 5° out of
   the true horizontal plane (true focal): clutter, a staircase, a slanted roof;
5. ``focal off``: the estimated vertical FoV is more than 10° from the truth (with an otherwise
   plausible triple);
6. ``other``.

It prints the counts per scene type (with the ground-truth |roll|, pitch and FoV of each group)
and, with ``--sheet DIR``, writes contact sheets of the worst crops of each stage: segments coloured
by their VP (red zenith, green / blue the horizontal VPs, grey none), the true horizon in white,
ours in yellow, with the numbers in the corner.
"""

from __future__ import annotations

import argparse
import sys
from collections import Counter, defaultdict
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import shared_data_dir  # noqa: E402
from bench_crops import build_crops  # noqa: E402

from ctrlc_core import camera  # noqa: E402
from ctrlc_core import classical as C  # noqa: E402
from ctrlc_core import evaluate as E  # noqa: E402

STAGES = ("no zenith", "zenith from a horizontal family", "zenith off", "horizontal VP off the horizon", "focal off", "other")
COLOURS = {0: (255, 60, 60), 1: (60, 220, 60), 2: (80, 140, 255), -1: (150, 150, 150)}


def elevation_deg(vp: np.ndarray, k_n: np.ndarray, up: np.ndarray) -> float:
    """Angle of a VP's direction (through K) above or below the plane orthogonal to ``up``."""
    d = camera.unit(np.linalg.solve(k_n, vp))
    return float(np.degrees(np.arcsin(min(1.0, abs(d @ up)))))


def classify(est, rec, err: dict) -> str | None:
    if err["horizon_error"] <= 0.05 and err["up_error_deg"] <= 5.0:
        return None
    if est.status in (C.NO_VERTICAL_SUPPORT, C.TOO_FEW_LINES):
        return STAGES[0]
    k_n = rec.intrinsics_n
    up = rec.up
    if elevation_deg(est.zenith_vp, k_n, up) < 15.0:
        return STAGES[1]
    if err["zenith_error_deg"] > 5.0:
        return STAGES[2]
    if any(elevation_deg(v, k_n, up) > 5.0 for v in est.horizontal_vps):
        return STAGES[3]
    if err["fov_error_deg"] > 10.0:
        return STAGES[4]
    return STAGES[5]


def draw(img: np.ndarray, est, rec, err: dict, title: str) -> np.ndarray:
    out = (img.astype(np.float32) * 0.55).astype(np.uint8).copy()
    segs = est.lineset.segments_px
    for s, a in zip(segs, est.assignment):
        cv2.line(out, (int(s[0]), int(s[1])), (int(s[2]), int(s[3])), COLOURS[int(a)], 2, cv2.LINE_AA)
    w, h = rec.width, rec.height
    for line, col in ((rec.horizon, (255, 255, 255)), (est.horizon, (255, 230, 0))):
        p = camera.horizon_border_points_px(line, w, h)
        if np.isfinite(p).all() and np.abs(p).max() < 1e5:
            cv2.line(out, (int(p[0, 0]), int(p[0, 1])), (int(p[1, 0]), int(p[1, 1])), col, 2, cv2.LINE_AA)
    txt = [title, f"{est.status}  hor {err['horizon_error']:.3f}  up {err['up_error_deg']:.1f}",
           f"GT p {np.degrees(rec.pitch):+.0f} r {np.degrees(rec.roll):+.0f} fov {np.degrees(rec.vfov):.0f}",
           f"us p {np.degrees(est.pitch):+.0f} r {np.degrees(est.roll):+.0f} fov {np.degrees(est.vfov):.0f}"]
    for i, t in enumerate(txt):
        cv2.putText(out, t, (6, 22 + 22 * i), cv2.FONT_HERSHEY_SIMPLEX, 0.6, (255, 255, 255), 2, cv2.LINE_AA)
    return out


def sheet(tiles: list, cols: int = 4, tile_w: int = 400) -> np.ndarray:
    rs = [cv2.resize(t, (tile_w, int(round(t.shape[0] * tile_w / t.shape[1])))) for t in tiles]
    th = max(t.shape[0] for t in rs)
    rows = []
    for i in range(0, len(rs), cols):
        row = [np.pad(t, ((0, th - t.shape[0]), (0, 0), (0, 0))) for t in rs[i:i + cols]]
        row += [np.zeros_like(row[0])] * (cols - len(row))
        rows.append(np.concatenate(row, axis=1))
    return np.concatenate(rows, axis=0)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("/tmp/ctrlc_crop_bench"))
    parser.add_argument("--crops-per-pano", type=int, default=4)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--sheet", type=Path)
    parser.add_argument("--worst", type=int, default=12, help="crops per stage on the contact sheets")
    parser.add_argument("--focal", choices=("estimated", "true"), default="estimated")
    parser.add_argument("--rows", type=Path, help="bench_crops.py --json output: adds the peer's summed error per stage")
    args = parser.parse_args()
    peer = {}
    if args.rows:
        import json

        peer = {r["image"]: min(r["horizon_error"], 0.25) for r in json.loads(args.rows.read_text())["lu-vp-detect (true focal)"]}
    records = build_crops(shared_data_dir() / "panoramas", args.out, args.crops_per_pano, args.seed)
    found = defaultdict(list)
    found_peer = defaultdict(list)
    counts: dict = defaultdict(Counter)
    for rec in records:
        img = rec.load_image()
        est = C.estimate(img, seed=args.seed, focal_px=rec.focal_px if args.focal == "true" else None)
        err = E.image_errors(est, rec)
        stage = classify(est, rec, err)
        counts[rec.meta["scene"]][stage or "fine"] += 1
        if stage:
            found[stage].append((min(err["horizon_error"], 0.25), rec, est, err, img))
        found_peer[stage or "fine"].append(peer.get(str(rec.image_path), np.nan))
    scenes = sorted(counts)
    print("| stage | " + " | ".join(scenes) + " | all | GT |roll| / pitch / FoV median (deg) | summed horizon error (clipped at 0.25) | peer's on the same crops |")
    print("|---|" + "---|" * (len(scenes) + 4))
    for stage in ("fine",) + STAGES:
        n = [counts[s][stage] for s in scenes]
        items = found.get(stage, [])
        gt = (f"{np.median([abs(np.degrees(r.roll)) for _, r, *_ in items]):.0f} / {np.median([np.degrees(r.pitch) for _, r, *_ in items]):+.0f} / "
              f"{np.median([np.degrees(r.vfov) for _, r, *_ in items]):.0f}") if items else ""
        tot = f"{sum(e for e, *_ in items):.2f}" if items else ""
        print(f"| {stage} | " + " | ".join(map(str, n)) + f" | {sum(n)} | {gt} | {tot} | {np.sum(found_peer[stage]):.2f} |")
    if args.sheet:
        args.sheet.mkdir(parents=True, exist_ok=True)
        for stage, items in found.items():
            items.sort(key=lambda t: -t[0])
            tiles = [draw(img, est, rec, err, f"{rec.meta['scene']} {Path(rec.name).parts[1][:28]}") for _, rec, est, err, img in items[: args.worst]]
            path = args.sheet / f"{stage.replace(' ', '_')}.png"
            cv2.imwrite(str(path), sheet(tiles)[:, :, ::-1])
            print(f"wrote {path} ({len(tiles)} of {len(items)})")


if __name__ == "__main__":
    main()
