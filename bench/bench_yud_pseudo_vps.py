"""Pseudo horizontal VPs against the true York Urban VPs (51 training images).

    .venv/bin/python bench/bench_yud_pseudo_vps.py [--seeds 0 1 2]

LSD, then the label pipeline with the GT zenith and GT horizon; the pseudo VPs are matched
one-to-one to the two GT horizontal VPs and the angle between 3-D directions (GT focal and
principal point) is reported, with label counts.
"""

from __future__ import annotations

import argparse

import cv2
import numpy as np

from _common import machine, shared_data_dir
from ctrlc_core import labels as LB
from ctrlc_core import lines as L
from ctrlc_core.data.formats import read_york_urban_csv
from ctrlc_core.metrics import matched_direction_errors_deg


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, nargs="+", default=[0])
    parser.add_argument("--num-pairs", type=int, default=LB.DEFAULT_NUM_PAIRS)
    parser.add_argument("--inlier-deg", type=float, default=float(np.degrees(np.arcsin(LB.POSITIVE_THRESHOLD))), help="inlier threshold, asin of d")
    parser.add_argument("--calibrated-horizon", action="store_true", help="pass the GT focal to the horizon test")
    args = parser.parse_args()
    gt = shared_data_dir() / "yud_train" / "gt.csv"
    if not gt.exists():
        raise SystemExit(f"York Urban data not found at {gt}")
    records = read_york_urban_csv(gt)
    line_sets = [L.extract_lines(cv2.imread(str(r.image_path))[:, :, ::-1]) for r in records]
    print(f"machine: {machine()}")
    errors, missing = [], 0
    totals = {k: {"positive": 0, "negative": 0, "ignored": 0} for k in ("zenith", "horizontal")}
    for seed in args.seeds:
        for rec, ls in zip(records, line_sets):
            focal_n = rec.focal_px * 2.0 / min(rec.width, rec.height) if args.calibrated_horizon else None
            tr = LB.trace_labels(ls.lines, ls.lengths, rec.zenith_vp, rec.horizon, num_pairs=args.num_pairs, seed=seed, focal_n=focal_n,
                                 inlier_threshold=float(np.sin(np.radians(args.inlier_deg))))
            e = matched_direction_errors_deg(rec.direction_from_point(tr.horizontal_vps), rec.horizontal_dirs)
            errors.extend(e)
            missing += 2 - len(e)
            for k, v in tr.label_counts().items():
                for kk, n in v.items():
                    totals[k][kk] += n
    errors = np.array(errors)
    n_lines = sum(len(ls) for ls in line_sets) * len(args.seeds)
    print(f"{len(records)} images x seeds {args.seeds}, {args.num_pairs} pairs, inlier threshold sin {args.inlier_deg:.2f} deg, calibrated horizon test: {args.calibrated_horizon}")
    print(f"pseudo-VP direction error: median {np.median(errors):.2f} deg, mean {errors.mean():.2f} deg, "
          f"<= 2 deg: {np.mean(errors <= 2) * 100:.0f}%, <= 5 deg: {np.mean(errors <= 5) * 100:.0f}%, VPs not found: {missing}")
    for k, v in totals.items():
        print(f"{k} labels over {n_lines} lines: " + ", ".join(f"{kk} {n} ({n / n_lines * 100:.1f}%)" for kk, n in v.items()))


if __name__ == "__main__":
    main()
