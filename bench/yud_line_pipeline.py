"""The classical line pipeline against York Urban's hand-labelled segments (labelled_segments.csv).

    PYTHONPATH=. .venv/bin/python bench/yud_line_pipeline.py [--seed 0] [--tol-px 2] [--tol-deg 2]

Two questions, on the 51 training images:

1. How many labelled segments does LSD recover? An LSD segment (``lines.extract_lines``, the
   estimator's input, >= 10 px) covers a labelled one where both its end points lie within
   ``--tol-px`` of the labelled segment's line and its direction within ``--tol-deg``; the part of
   the labelled segment it covers is its projection onto it. A labelled segment is recovered when
   the LSD segments together cover at least half of its length (also reported: 90%, and the
   covered fraction of all labelled length).
2. How often does our per-line assignment agree with the label? Each LSD segment that covers a
   labelled segment (by the same test, at least half of the LSD segment's own length lying on it)
   takes that label: the zenith, or one of the two horizontal VPs. Our zenith is compared with the
   label's zenith; our horizontal VPs are matched to the ground truth's two horizontal directions
   (``gt.csv``, our VPs back-projected with the TRUE intrinsics, the pairing with the larger summed
   |cos|). Reported: the fraction of labelled LSD segments we give the same VP, another VP, or none,
   and how many of the segments we assign to a VP lie on a labelled segment at all.

Labels: ``vp`` 1, 2, 3 = hvp1, zenith, hvp2 (the README); end points are MATLAB 1-based (minus 1).
"""

from __future__ import annotations

import argparse
import csv
import datetime
import sys
from collections import defaultdict
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import machine, shared_data_dir  # noqa: E402

from ctrlc_core import camera  # noqa: E402
from ctrlc_core import classical as C  # noqa: E402
from ctrlc_core import lines as L  # noqa: E402
from ctrlc_core.data.formats import read_york_urban_csv  # noqa: E402
from ctrlc_core.imageio import read_rgb  # noqa: E402

LABEL_ROLE = {1: "hvp1", 2: "zenith", 3: "hvp2"}


def read_labels(path: Path) -> dict:
    """name -> ((n, 4) 0-based pixel segments, (n,) labels 1/2/3)."""
    out = defaultdict(lambda: ([], []))
    with open(path, newline="") as fh:
        for row in csv.DictReader(fh):
            segs, labs = out[row["name"]]
            segs.append([float(row[k]) - 1.0 for k in ("x1", "y1", "x2", "y2")])
            labs.append(int(row["vp"]))
    return {k: (np.array(v[0]), np.array(v[1])) for k, v in out.items()}


def coverage(lab: np.ndarray, lsd: np.ndarray, tol_px: float, tol_deg: float):
    """lab (M, 4), lsd (N, 4) pixel segments -> (on (M, N) bool: LSD segment j lies on labelled i,
    interval (M, N, 2): its projection onto i as fractions of i's length, clipped to [0, 1],
    own (M, N): the fraction of LSD segment j's length that falls inside labelled segment i)."""
    p, q = lab[:, :2], lab[:, 2:]
    d = q - p
    length = np.maximum(np.linalg.norm(d, axis=1), 1e-9)
    u = d / length[:, None]
    nrm = np.stack([-u[:, 1], u[:, 0]], axis=1)
    a, b = lsd[:, :2], lsd[:, 2:]
    dist_a = np.abs(((a[None] - p[:, None]) * nrm[:, None]).sum(-1))
    dist_b = np.abs(((b[None] - p[:, None]) * nrm[:, None]).sum(-1))
    e = b - a
    e_len = np.maximum(np.linalg.norm(e, axis=1), 1e-9)
    cos = np.abs((u[:, None] * (e / e_len[:, None])[None]).sum(-1))
    on = (dist_a <= tol_px) & (dist_b <= tol_px) & (cos >= np.cos(np.radians(tol_deg)))
    ta = ((a[None] - p[:, None]) * u[:, None]).sum(-1) / length[:, None]
    tb = ((b[None] - p[:, None]) * u[:, None]).sum(-1) / length[:, None]
    lo, hi = np.minimum(ta, tb), np.maximum(ta, tb)
    inside = np.clip(np.minimum(hi, 1.0) - np.maximum(lo, 0.0), 0.0, None)
    own = inside * length[:, None] / e_len[None]
    return on, np.stack([np.clip(lo, 0, 1), np.clip(hi, 0, 1)], axis=-1), own


def covered_fraction(intervals: np.ndarray) -> float:
    """Union length of (k, 2) intervals in [0, 1]."""
    if len(intervals) == 0:
        return 0.0
    iv = intervals[np.argsort(intervals[:, 0])]
    total, start, end = 0.0, iv[0, 0], iv[0, 1]
    for s, e in iv[1:]:
        if s > end:
            total += end - start
            start, end = s, e
        else:
            end = max(end, e)
    return total + end - start


def match_horizontal(hvps: np.ndarray, k_n: np.ndarray, gt_dirs: np.ndarray) -> dict:
    """Our horizontal VP rows (k, 3) -> {row + 1: "hvp1" | "hvp2"} by the pairing of largest |cos|."""
    if len(hvps) == 0:
        return {}
    d = camera.unit(np.linalg.solve(k_n, np.asarray(hvps).T).T)
    c = np.abs(d @ gt_dirs.T)  # (k, 2)
    if len(hvps) == 1:
        return {1: ("hvp1", "hvp2")[int(np.argmax(c[0]))]}
    straight, crossed = c[0, 0] + c[1, 1], c[0, 1] + c[1, 0]
    return {1: "hvp1", 2: "hvp2"} if straight >= crossed else {1: "hvp2", 2: "hvp1"}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--tol-px", type=float, default=2.0)
    parser.add_argument("--tol-deg", type=float, default=2.0)
    args = parser.parse_args()
    root = shared_data_dir() / "yud_train"
    if not (root / "labelled_segments.csv").exists():
        raise SystemExit(f"{root / 'labelled_segments.csv'} not found")
    labels = read_labels(root / "labelled_segments.csv")
    n_lab = defaultdict(int)
    rec50 = defaultdict(int)
    rec90 = defaultdict(int)
    len_all = defaultdict(float)
    len_cov = defaultdict(float)
    agree = defaultdict(lambda: defaultdict(int))
    n_lsd = n_lsd_labelled = n_assigned = n_assigned_labelled = 0
    for r in read_york_urban_csv(root / "gt.csv"):
        lab, role = labels.get(r.name, (np.zeros((0, 4)), np.zeros(0, int)))
        ls = L.extract_lines(read_rgb(r.image_path))
        est = C.estimate_from_lines(ls, seed=args.seed)
        on, iv, own = coverage(lab, ls.segments_px, args.tol_px, args.tol_deg)
        lab_len = np.linalg.norm(lab[:, 2:] - lab[:, :2], axis=1)
        for i in range(len(lab)):
            frac = covered_fraction(iv[i][on[i]])
            key = LABEL_ROLE[int(role[i])]
            n_lab[key] += 1
            rec50[key] += frac >= 0.5
            rec90[key] += frac >= 0.9
            len_all[key] += lab_len[i]
            len_cov[key] += frac * lab_len[i]
        k_n = camera.normalization_matrix(r.width, r.height) @ r.K
        ours = {0: "zenith", **match_horizontal(est.horizontal_vps, k_n, r.horizontal_dirs)}
        n_lsd += len(ls)
        for j in range(len(ls)):
            hits = np.flatnonzero(on[:, j] & (own[:, j] >= 0.5))
            n_assigned += int(est.assignment[j] >= 0)
            n_assigned_labelled += int(est.assignment[j] >= 0 and len(hits) > 0)
            if len(hits) == 0:
                continue
            n_lsd_labelled += 1
            truth = LABEL_ROLE[int(role[hits[np.argmax(own[hits, j])]])]
            a = int(est.assignment[j])
            got = "none" if a < 0 else ours.get(a, "none")
            agree[truth]["same" if got == truth else "none" if got == "none" else "other"] += 1

    print(f"York Urban train (51): LSD against the labelled segments; tolerance {args.tol_px:g} px, {args.tol_deg:g}°; seed {args.seed}; "
          f"{datetime.datetime.now():%Y-%m-%d %H:%M}")
    print(f"machine: {machine()}")
    print()
    print("| labelled VP | labelled segments | recovered ≥ 50% of length | ≥ 90% | labelled length covered |")
    print("|---|---|---|---|---|")
    for key in ("zenith", "hvp1", "hvp2", "all"):
        keys = ("zenith", "hvp1", "hvp2") if key == "all" else (key,)
        n, a50, a90 = (sum(d[k] for k in keys) for d in (n_lab, rec50, rec90))
        lc, la = sum(len_cov[k] for k in keys), sum(len_all[k] for k in keys)
        print(f"| {key} | {n} | {a50} ({100 * a50 / n:.1f}%) | {a90} ({100 * a90 / n:.1f}%) | {100 * lc / la:.1f}% |")
    print()
    print(f"LSD segments: {n_lsd}, of which {n_lsd_labelled} ({100 * n_lsd_labelled / n_lsd:.1f}%) lie on a labelled segment; "
          f"we assign {n_assigned} to a VP, of which {n_assigned_labelled} ({100 * n_assigned_labelled / max(n_assigned, 1):.1f}%) lie on a labelled segment")
    print()
    print("| label of the LSD segment | LSD segments | our assignment: same VP | another VP | none |")
    print("|---|---|---|---|---|")
    for key in ("zenith", "hvp1", "hvp2", "all"):
        keys = ("zenith", "hvp1", "hvp2") if key == "all" else (key,)
        same, other, none = (sum(agree[k][w] for k in keys) for w in ("same", "other", "none"))
        n = same + other + none
        print(f"| {key} | {n} | {100 * same / n:.1f}% | {100 * other / n:.1f}% | {100 * none / n:.1f}% |")


if __name__ == "__main__":
    main()
