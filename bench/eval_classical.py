"""The weight-free classical estimator on real images with ground truth.

    .venv/bin/python bench/eval_classical.py [--views 3] [--seed 0] [--no-panoramas] [--json out.json]

1. York Urban, training half (51 real 640x480 photos, true K with its off-centre principal point;
   the estimator assumes the centre). Horizon compared in pixels at the true image borders, against
   both ground-truth definitions: (a) the image of the plane orthogonal to the ``gt.csv`` zenith
   (the table's column) and (b) the line through the two horizontal VPs of ``gt_nonorthogonal.csv``.
2. Perspective crops of the shared panoramas (``ctrlc_core.data.panorama.perspective_from_equirect``,
   640x480, GSV protocol: FoV 40-80°, pitch -30..40°, roll -20..20°, yaw uniform; ``--views`` per
   panorama, seeded), scored per MANIFEST.tsv ``scene`` (indoor, outdoor, outdoor-natural).
   Skipped when the panorama module or the data is missing.

Prints one markdown table (machine and date above it), then per set the 95% bootstrap interval
of the horizon AUC over its images (``metrics.horizon_auc_interval``). Time is the whole ``classical.estimate``
call (LSD included): per York Urban image the median of ``--repeats`` calls, then the median over
the images (panorama crops: one call each).
"""

from __future__ import annotations

import argparse
import csv
import datetime
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import machine, shared_data_dir  # noqa: E402

from ctrlc_core import classical as C  # noqa: E402
from ctrlc_core import evaluate as E  # noqa: E402
from ctrlc_core import report  # noqa: E402
from ctrlc_core import metrics as M  # noqa: E402
from ctrlc_core.data.formats import read_york_urban_csv  # noqa: E402
from ctrlc_core.data.records import record_from_camera  # noqa: E402

GSV = dict(vfov_deg=(40.0, 80.0), pitch_deg=(-30.0, 40.0), roll_deg=(-20.0, 20.0))


def panorama_records(pano_dir: Path, views: int, seed: int, width: int = 640, height: int = 480) -> dict:
    """{scene: [EvalRecord]} of seeded GSV-protocol crops, or {} when the panorama module is absent."""
    try:
        from ctrlc_core.data.panorama import perspective_from_equirect
    except ImportError:
        return {}
    import cv2

    rng = np.random.default_rng(seed)
    out: dict = {}
    with open(pano_dir / "MANIFEST.tsv", newline="") as fh:
        rows = list(csv.DictReader(fh, delimiter="\t"))
    for row in rows:
        bgr = cv2.imread(str(pano_dir / row["file"]), cv2.IMREAD_COLOR)
        if bgr is None:
            continue
        pano = bgr[:, :, ::-1]
        for k in range(views):
            vfov, pitch, roll = (np.radians(rng.uniform(*GSV[key])) for key in ("vfov_deg", "pitch_deg", "roll_deg"))
            yaw = rng.uniform(-np.pi, np.pi)
            img, geo = perspective_from_equirect(pano, width, height, vfov, pitch, roll, yaw)
            out.setdefault(row["scene"], []).append(record_from_camera(f"{row['file']}#{k}", geo, np.ascontiguousarray(img), yaw=yaw))
    return out


def auc_text(s: dict) -> str:
    return " ".join(f"{name} " + "/".join(f"{v * 100:.1f}" for v in s[f"{name}_auc"].values()) for name in ("pitch", "roll", "fov"))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--views", type=int, default=3, help="crops per panorama")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--no-panoramas", action="store_true")
    parser.add_argument("--repeats", type=int, default=3, help="calls per York Urban image; the median time is kept")
    parser.add_argument("--json", type=Path, help="write per-image rows and summaries here")
    args = parser.parse_args()

    method = lambda img: C.estimate(img, seed=args.seed)  # noqa: E731
    results = {}
    gt = shared_data_dir() / "yud_train" / "gt.csv"
    if gt.exists():
        results["York Urban train (51)"] = E.evaluate(method, E.records_from_york_urban(read_york_urban_csv(gt)), repeats=args.repeats)
    else:
        print(f"York Urban data not found at {gt}: skipped")
    pano_dir = shared_data_dir() / "panoramas"
    if not args.no_panoramas:
        if not (pano_dir / "MANIFEST.tsv").exists():
            print(f"panoramas not found at {pano_dir}: skipped")
        else:
            groups = panorama_records(pano_dir, args.views, args.seed)
            if not groups:
                print("ctrlc_core.data.panorama not available: panorama crops skipped")
            for scene in sorted(groups):
                results[f"panorama crops, {scene}"] = E.evaluate(method, groups[scene])

    print(f"classical estimator (ctrlc_core.classical, defaults, seed {args.seed}); {datetime.datetime.now():%Y-%m-%d %H:%M}")
    print(f"machine: {machine()}")
    print()
    print(report.TABLE_HEADER.replace("| method |", "| data |").replace("horizon AUC %", "horizon AUC % (a)"))
    for name, res in results.items():
        print(report.format_summary(name, res.summary))
    print()
    for name, res in results.items():
        s = res.summary
        hor = res.column("horizon_error")
        lo, hi = M.horizon_auc_interval(hor)
        print(f"{name}: horizon AUC 95% bootstrap interval over the images {lo * 100:.1f}–{hi * 100:.1f}%; "
              f"AUC@1/5/10° {auc_text(s)}; status {s['status']}")
        if "horizon_auc_nonorthogonal" in s:
            lo, hi = s["horizon_auc_nonorthogonal_interval"]
            print(f"{name}: horizon AUC (a) plane orthogonal to the gt.csv zenith {s['horizon_auc'] * 100:.2f}%; "
                  f"(b) line through the gt_nonorthogonal.csv horizontal VPs {s['horizon_auc_nonorthogonal'] * 100:.2f}% "
                  f"(95% interval {lo * 100:.1f}–{hi * 100:.1f}%)")
    if args.json:
        args.json.write_text(json.dumps({k: {"summary": v.summary, "rows": v.rows} for k, v in results.items()}, indent=1, default=float))


if __name__ == "__main__":
    main()
