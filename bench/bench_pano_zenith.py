"""Do vertical structures in real panorama crops converge to the crop's GT zenith?

    .venv/bin/python bench/bench_pano_zenith.py [--crops 3] [--seed 0]

For every panorama in the shared set, crops with GSV-protocol cameras (FoV 40-80, pitch -30..40,
roll -20..20 deg, 640x480). LSD; the near-vertical lines (the official subset, within 22.5 deg of
the image vertical) stand in for lines of vertical structures; we report the fraction the label
pipeline marks as converging to the GT zenith (d <= sin 2 deg), and the same with a wrong ground
truth (roll sign flipped, pitch sign flipped) as a control. Per scene type of MANIFEST.tsv.
"""

from __future__ import annotations

import argparse
import csv

import cv2
import numpy as np

from _common import machine, shared_data_dir
from ctrlc_core import camera
from ctrlc_core import labels as LB
from ctrlc_core import lines as L
from ctrlc_core.data.panorama import perspective_from_equirect


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--crops", type=int, default=3)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    root = shared_data_dir() / "panoramas"
    rows = list(csv.DictReader(open(root / "MANIFEST.tsv"), delimiter="\t"))
    rng = np.random.default_rng(args.seed)
    stats: dict[str, dict[str, list]] = {}
    print(f"machine: {machine()}")
    for row in rows:
        pano = cv2.imread(str(root / row["file"]))
        if pano is None:
            print(f"skipped unreadable {row['file']}")
            continue
        pano = pano[:, :, ::-1]  # RGB, as everywhere in core
        group = row["scene"]  # indoor, outdoor (man-made), outdoor-natural
        for _ in range(args.crops):
            vfov, pitch, roll = np.radians([rng.uniform(40, 80), rng.uniform(-30, 40), rng.uniform(-20, 20)])
            yaw = rng.uniform(-np.pi, np.pi)
            view, cam = perspective_from_equirect(pano, 640, 480, vfov, pitch, roll, yaw)
            segs = L.detect_segments_px(view)
            segs_n = L.normalize_segments(segs, 640, 480)
            vert = L.near_vertical_mask(segs_n)
            lines = L.segments_to_lines(segs_n[vert])
            s = stats.setdefault(group, {"true": [], "roll_flipped": [], "pitch_flipped": [], "n": []})
            for key, (p, r) in {"true": (pitch, roll), "roll_flipped": (pitch, -roll), "pitch_flipped": (-pitch, roll)}.items():
                zenith = camera.CameraGeometry(640, 480, p, r, vfov).zenith_vp
                lab = LB.convergence_labels(lines, zenith)[:, 0]
                s[key].append(((lab == 1).sum(), len(lab)))
            s["n"].append(len(lines))
    print(f"crops per panorama: {args.crops}, seed {args.seed}, 640x480, GSV ranges")
    for group, s in stats.items():
        n_crops = len(s["n"])
        parts = []
        for key in ("true", "roll_flipped", "pitch_flipped"):
            pos = sum(a for a, _ in s[key])
            tot = sum(b for _, b in s[key])
            parts.append(f"{key}: {pos / max(tot, 1) * 100:.1f}%")
        print(f"{group}: {n_crops} crops, {sum(s['n'])} near-vertical lines; converging to the zenith: " + ", ".join(parts))


if __name__ == "__main__":
    main()
