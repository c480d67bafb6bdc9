"""Do ctrlc's priors help COLMAP? Renders multi-view street scenes with known cameras, runs
pycolmap's SIFT extraction, exhaustive matching and the incremental and global mappers on four
databases per scene, and measures each model against the truth (``ctrlc_core/colmap/sfm.py``):

* ``none``: COLMAP's import alone (no focal prior: it starts at 1.2 x the long side);
* ``wrong focal``: every camera's focal set to 1.6 x the truth and marked as a prior (a bad EXIF);
* ``ctrlc``: ``ctrlc colmap`` on the new database (focal and gravity priors, --method auto);
* ``ctrlc over wrong``: ``ctrlc colmap --overwrite`` on the ``wrong focal`` database.

Usage: python bench/colmap_priors.py [--scenes 10] [--views 12] [--out out/colmap_priors]
Prints a Markdown table (docs/BENCHMARKS.md) and writes OUT/results.json.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import os
import platform
import shutil
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from apps.cli import main as ctrlc  # noqa: E402
from ctrlc_core.colmap import database as D  # noqa: E402
from ctrlc_core.colmap import sfm  # noqa: E402
from ctrlc_core.data.multiview import render_views  # noqa: E402

CONDITIONS = ("none", "wrong focal", "ctrlc", "ctrlc over wrong")
CORRECT_RMS_M = 0.25  # a model whose camera centres fit the truth this well (after the similarity) is right


def quiet_ctrlc(argv: list[str]) -> int:
    with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
        return ctrlc(argv)


def build_database(condition: str, db: Path, images: Path, truth: dict) -> None:
    if condition in ("none", "wrong focal", "ctrlc over wrong"):
        D.import_images(db, images, "per-image")
    if condition in ("wrong focal", "ctrlc over wrong"):
        D.write_priors(db, {}, {im.camera_id: 1.6 * truth[im.name].focal_px for im in D.read_images(db)})
    if condition == "ctrlc":
        assert quiet_ctrlc(["colmap", str(db), "--image-path", str(images), "--camera-mode", "per-image", "--no-progress"]) == 0
    if condition == "ctrlc over wrong":
        assert quiet_ctrlc(["colmap", str(db), "--image-path", str(images), "--overwrite", "--no-progress"]) == 0


def bootstrap_median(groups: list[np.ndarray], n: int = 2000, seed: int = 0) -> tuple[float, float, float]:
    """Median of the pooled values and a 95% interval from resampling the scenes."""
    groups = [g for g in groups if len(g)]
    if not groups:
        return float("nan"), float("nan"), float("nan")
    rng = np.random.default_rng(seed)
    stats = [np.median(np.concatenate([groups[i] for i in rng.integers(len(groups), size=len(groups))])) for _ in range(n)]
    return float(np.median(np.concatenate(groups))), float(np.percentile(stats, 2.5)), float(np.percentile(stats, 97.5))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenes", type=int, default=10)
    ap.add_argument("--views", type=int, default=12)
    ap.add_argument("--out", default="out/colmap_priors")
    args = ap.parse_args()
    out = Path(args.out)
    shutil.rmtree(out, ignore_errors=True)
    rows = []
    t0 = time.time()
    for seed in range(1, args.scenes + 1):
        scene = render_views(seed, args.views, 640, 480, spacing_m=0.8, vfov_deg=(45.0, 70.0))
        images = out / f"scene{seed:02d}" / "images"
        scene.write_images(images)
        for condition in CONDITIONS:
            for mapper in sfm.MAPPERS:
                folder = out / f"scene{seed:02d}" / f"{condition.replace(' ', '_')}-{mapper}"
                folder.mkdir(parents=True)
                db = folder / "database.db"
                build_database(condition, db, images, scene.truth)
                t = time.time()
                rec = sfm.reconstruct(db, images, folder / "sparse", mapper=mapper, num_threads=1)
                e = sfm.reconstruction_errors(rec, scene.truth)
                rows.append(dict(scene=seed, condition=condition, mapper=mapper, seconds=time.time() - t, **e.summary(),
                                 gravity_deg=e.gravity_deg.tolist(), upright_deg=e.upright_deg.tolist(),
                                 focal_rel=e.focal_rel.tolist()))
                print(f"scene {seed} {condition:16s} {mapper:11s} registered {e.registered}/{e.total} "
                      f"rms {e.alignment_rms_m:.3f} m", file=sys.stderr, flush=True)
    (out / "results.json").write_text(json.dumps(rows, indent=1))
    print(f"\n{args.scenes} scenes x {args.views} views, 640x480, per-image cameras, vFoV 45-70 deg; "
          f"{time.time() - t0:.0f} s; {platform.processor() or platform.machine()}, {os.cpu_count()} cores\n")
    print("| mapper | priors | registered | right models | gravity error after similarity, median ° [95% CI] "
          "| upright error, no alignment, median ° [95% CI] | focal error, median % [95% CI] |")
    print("|---|---|---|---|---|---|---|")
    for mapper in sfm.MAPPERS:
        for condition in CONDITIONS:
            sel = [r for r in rows if r["mapper"] == mapper and r["condition"] == condition]
            reg = sum(r["registered"] for r in sel)
            tot = sum(r["total"] for r in sel)
            right = sum(1 for r in sel if r["alignment_rms_m"] == r["alignment_rms_m"] and r["alignment_rms_m"] < CORRECT_RMS_M)
            cells = []
            for key, scale in (("gravity_deg", 1.0), ("upright_deg", 1.0), ("focal_rel", 100.0)):
                m, lo, hi = bootstrap_median([np.asarray(r[key]) * scale for r in sel])
                cells.append(f"{m:.2f} [{lo:.2f}, {hi:.2f}]")
            print(f"| {mapper} | {condition} | {reg}/{tot} | {right}/{len(sel)} | " + " | ".join(cells) + " |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
