"""Tune and measure ``--method auto`` on the project's own data: York Urban train (51 images,
horizon definition (a)), random-camera crops of the 15 panoramas that validate the shipped network
(its model card's held-out list: the only ones of ``../shared/data/panoramas`` it never trained
on), and crops of the 104 panoramas it trained on.

    .venv/bin/python bench/tune_auto.py [--crops-per-pano 6] [--trained-crops-per-pano 2] [--out out/tune_auto]

For every image it runs each single route once and caches the answers (``OUT/answers.json``):
the classical estimator, the network, the network + line-score refinement, and the classical
estimator with the network's FoV as its FoV prior. Then it scores the candidate policies of
``ctrlc_core.auto`` over a grid of thresholds: horizon AUC per set with a 95% bootstrap
interval over the images (``metrics.horizon_auc_interval``), and the median time per image.
The markdown goes to stdout (for docs/BENCHMARKS.md).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from datetime import datetime
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "bench"))

from _common import machine, manifest_rows, shared_data_dir, shipped_held_out  # noqa: E402

from ctrlc_core import metrics as M  # noqa: E402
from ctrlc_core import classical  # noqa: E402
from ctrlc_core.calibrate import ClassicalCalibrator, build_calibrator, classical_calibrate  # noqa: E402
from ctrlc_core.data.formats import load_records  # noqa: E402
from ctrlc_core.data.records import load_panorama, loaded_record, panorama_crop_record  # noqa: E402
from ctrlc_core.data.splits import PROTOCOLS, sample_view  # noqa: E402
from ctrlc_core.evaluate import image_errors  # noqa: E402
from ctrlc_core.refine import DEFAULT_REFINE, refine_calibration  # noqa: E402
from ctrlc_core.report import confidence_line  # noqa: E402

SHARED = shared_data_dir()
UNSEEN_FROM_ROW = 60  # the demo network of 15 December trained and validated on the MANIFEST rows before this one
UNSEEN = "crops, panoramas the network never trained on"
TRAINED = "crops, the network's training panoramas"


THRESHOLD_GRID = (0.0, 0.1, 0.2, 0.3, 0.4, 0.5)


def classical_with_fov_prior(image, network_calibration, options):
    """The experiment: the classical estimator with the network's FoV as its FoV prior (what it
    falls back to when orthogonality leaves the focal unresolved), clipped to its searched range."""
    import dataclasses

    lo, hi = classical.DEFAULT_PARAMS.fov_range_deg
    params = dataclasses.replace(classical.DEFAULT_PARAMS, fov_prior_deg=float(np.clip(np.degrees(network_calibration.vfov), lo, hi)))
    return classical_calibrate(image, seed=options.seed, options=options, params=params)


def by_confidence(classical_answer, tau: float) -> str:
    """The other policy tried: the classical answer where its status found a zenith and its
    confidence reaches ``tau``, else the refined network's."""
    ok = classical_answer["status"] in ("ok", "focal_unresolved") and (classical_answer["confidence"] or 0) >= tau
    return "classical" if ok else "network+refine"


def york_urban(limit: int | None):
    _, recs = load_records(SHARED / "yud_train" / "gt.csv")
    for rec in recs[:limit]:
        yield "York Urban train", loaded_record(rec)


def network_split(folder: Path, rows: list | None = None) -> tuple[list, list]:
    """(training, validation) file names of the demo network's run of 15 December (an ancestor of
    the shipped weights, for the benches that compare with it): the shuffle
    split (seed 0, val_fraction 0.15) of the first 60 panoramas of the MANIFEST (``rows``, read
    when not given), the folder as it was (rebuilt over links)."""
    import tempfile

    rows = manifest_rows(folder) if rows is None else rows

    from ctrlc_core.data.sources import PanoramaSource, SourceOptions

    with tempfile.TemporaryDirectory() as tmp:
        for row in rows[:UNSEEN_FROM_ROW]:
            (Path(tmp) / row["file"]).symlink_to((folder / row["file"]).resolve())
        src = PanoramaSource(tmp, SourceOptions(split="shuffle", seed=0, val_fraction=0.15))
        return [p.name for p in src.train], [p.name for p in src.val]


def crops(per_pano: int, size=(640, 480), seed: int = 0, trained_per_pano: int = 2):
    """Crops of the panoramas the shipped network never trained on (``per_pano`` each: its
    validation panoramas) and of those it trained on (``trained_per_pano`` each)."""
    folder = SHARED / "panoramas"
    held = shipped_held_out()
    for k, row in enumerate(manifest_rows(folder)):
        group, n = (UNSEEN, per_pano) if row["file"] in held else (TRAINED, trained_per_pano)
        pano = load_panorama(folder / row["file"])
        rng = np.random.default_rng([seed, k])
        for j in range(n):
            fov, pitch, roll, yaw = sample_view(rng, PROTOCOLS["gsv"])
            yield group, panorama_crop_record(pano, size, *np.radians([fov, pitch, roll]), yaw, f"{row['file']}#{j}",
                                              scene=row.get("scene", ""))


def answer(cal, seconds: float) -> dict:
    return {"zenith_vp": np.asarray(cal.zenith_vp).tolist(), "horizon": np.asarray(cal.horizon).tolist(),
            "vfov": float(cal.vfov), "pitch": float(cal.pitch), "roll": float(cal.roll),
            "status": cal.status, "confidence": cal.confidence, "seconds": seconds,
            "refined": bool(getattr(cal, "refined", False))}


def run_routes(records, out: Path) -> list[dict]:
    from tqdm import tqdm

    network, _ = build_calibrator(method="network")
    auto, _ = build_calibrator(method="auto")
    classical = ClassicalCalibrator()
    rows = []
    for group, rec in tqdm(list(records), desc="routes", unit="img"):
        image = rec.image
        t = time.perf_counter()
        c = classical.calibrate(image)
        tc = time.perf_counter() - t
        t = time.perf_counter()
        n = network.calibrate(image)
        tn = time.perf_counter() - t
        t = time.perf_counter()
        nr = refine_calibration(n, DEFAULT_REFINE)
        tr = time.perf_counter() - t
        t = time.perf_counter()
        cf = classical_with_fov_prior(image, n, classical.options)
        tcf = time.perf_counter() - t
        t = time.perf_counter()
        a = auto.calibrate(image)
        ta = time.perf_counter() - t
        truth = {"width": rec.width, "height": rec.height, "horizon": np.asarray(rec.horizon).tolist(),
                 "pitch": rec.pitch, "roll": rec.roll, "vfov": rec.vfov}
        rows.append({"group": group, "name": rec.name or str(rec.image_path), "truth": truth,
                     "errors": {label: image_errors(cal, rec, line_labels=False)["horizon_error"]
                                for label, cal in (("classical", c), ("network", n), ("network+refine", nr),
                                                   ("classical+prior", cf), ("auto", a))},
                     "answers": {"classical": answer(c, tc), "network": answer(n, tn), "network+refine": answer(nr, tn + tr),
                                 "classical+prior": answer(cf, tn + tcf), "auto": {**answer(a, ta), "method": a.method}}})
    out.mkdir(parents=True, exist_ok=True)
    (out / "answers.json").write_text(json.dumps(rows))
    return rows


def auc_text(errors) -> str:
    errors = np.asarray(errors, float)
    lo, hi = M.horizon_auc_interval(errors)
    return f"{M.horizon_auc(errors) * 100:.1f} [{lo * 100:.1f}, {hi * 100:.1f}]"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--crops-per-pano", type=int, default=6)
    ap.add_argument("--trained-crops-per-pano", type=int, default=2)
    ap.add_argument("--yud-limit", type=int, default=None)
    ap.add_argument("--out", type=Path, default=REPO / "out" / "tune_auto")
    ap.add_argument("--reuse", action="store_true", help="score the cached answers again")
    args = ap.parse_args()
    cache = args.out / "answers.json"
    if args.reuse and cache.is_file():
        rows = json.loads(cache.read_text())
    else:
        rows = run_routes([*york_urban(args.yud_limit), *crops(args.crops_per_pano, trained_per_pano=args.trained_crops_per_pano)], args.out)
    groups = sorted({r["group"] for r in rows}, reverse=True)
    print(f"# {datetime.now().strftime('%Y-%m-%d %H:%M')}, {machine()}; command: {' '.join(sys.argv)}")
    counts = ", ".join(f"{g}: {sum(r['group'] == g for r in rows)} images" for g in groups)
    print(f"# {counts}\n")
    singles = ("classical", "network", "network+refine", "classical+prior", "auto")
    print("| method | " + " | ".join(f"{g}: horizon AUC % [95% CI]" for g in groups) + " | answered by the network | median s / image |")
    print("|---|" + "---|" * len(groups) + "---|---|")
    for label in singles:
        cells = [auc_text([r["errors"][label] for r in rows if r["group"] == g]) for g in groups]
        by_net = sum(r["answers"]["auto"]["method"] == "auto:network" for r in rows) if label == "auto" else "–"
        secs = np.median([r["answers"][label]["seconds"] for r in rows])
        print(f"| {label} | " + " | ".join(cells) + f" | {by_net} | {secs:.3f} |")
    for tau in THRESHOLD_GRID:
        cells, by_net = [], 0
        for g in groups:
            picks = [(r, by_confidence(r["answers"]["classical"], tau)) for r in rows if r["group"] == g]
            by_net += sum(p != "classical" for _, p in picks)
            cells.append(auc_text([r["errors"][p] for r, p in picks]))
        print(f"| classical if confidence ≥ {tau:g}, else network+refine | " + " | ".join(cells) + f" | {by_net} | – |")
    print("\nHow well each route's confidence tells the horizons within 0.05 H from the others (metrics.confidence_reliability):")
    for label in ("auto", "classical", "network+refine"):
        for g in groups:
            x = [r for r in rows if r["group"] == g]
            rel = M.confidence_reliability([r["answers"][label]["confidence"] for r in x], [r["errors"][label] for r in x])
            print(f"- {label}, {g}, " + confidence_line(rel))
    return 0


if __name__ == "__main__":
    sys.exit(main())
