"""Development benchmark of perspective crops of the shared panoramas: ours against lu-vp-detect.

    PYTHONPATH=. .venv/bin/python bench/bench_crops.py [--crops-per-pano 4] [--seed 0]
        [--out /tmp/ctrlc_crop_bench] [--lu-python /tmp/luvenv/bin/python] [--json rows.json]

The crops are written by ``ctrlc build-benchmark`` (``data.benchmark_builder.build_benchmark``):
GSV protocol (pitch uniform in -30..40°, roll -20..20°, vertical FoV 40-80°, yaw uniform),
``--crops-per-pano`` crops of each of the 60 panoramas at 640x640 (seed S) and as many at
640x480 (seed S + 1), all three splits together. The builder draws a view again (up to 5 times)
when the official pseudo-VP labelling finds fewer than two horizontal VPs in it, as the official
GSV/SUN360 generator does; the number of views given up is printed. A folder built before with
the same settings is reused.

Methods, one run, the same records and scoring (``ctrlc_core.evaluate``), per MANIFEST.tsv scene
(indoor, outdoor, outdoor-natural) and overall:

* ours: ``classical.estimate`` with nothing given (LSD included in the time);
* ours, true focal: ``classical.estimate(..., focal_px=f)`` (rotation only);
* with ``--baseline-src DIR``: another version's estimator (``_common.baseline_predictions``);
* lu-vp-detect given the true focal and the image centre (the crops' true principal point), in
  its own venv (set-up in ``bench/bench_lu_vp.py``); its FoV is the given one (error 0, not shown).

With ``--json`` the per-image rows (errors, status, confidence, scene) go to a file for the
failure study (``bench/diagnose_crops.py``).
"""

from __future__ import annotations

import argparse
import csv
import datetime
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import baseline_predictions, machine, shared_data_dir  # noqa: E402
from bench_lu_vp import lu_prediction, run_lu  # noqa: E402

from ctrlc_core import classical as C  # noqa: E402
from ctrlc_core import evaluate as E  # noqa: E402
from ctrlc_core import metrics as M  # noqa: E402
from ctrlc_core.data import benchmark_builder as B  # noqa: E402
from ctrlc_core.data.formats import load_official_list  # noqa: E402

SIZES = ((640, 640), (640, 480))


def build_crops(pano_dir: Path, out: Path, crops_per_pano: int, seed: int) -> list:
    """Build (or reuse) the two crop folders -> records of every split, each with meta scene and size."""
    scenes = {}
    with open(pano_dir / "MANIFEST.tsv", newline="") as fh:
        for row in csv.DictReader(fh, delimiter="\t"):
            scenes[Path(row["file"]).stem] = row["scene"]
    records = []
    for k, (w, h) in enumerate(SIZES):
        folder = out / f"gsv_{w}x{h}_n{crops_per_pano}_s{seed + k}"
        if not (folder / "build_report.json").exists():
            report = B.build_benchmark(pano_dir, folder, "gsv", crops_per_pano, (w, h), (1.0, 0.0, 0.0), seed + k)
            (folder / "build_report.json").write_text(json.dumps(report.as_dict(), indent=1))
        info = json.loads((folder / "build_report.json").read_text())
        print(f"{folder}: {sum(info['rows'].values())} crops, {info['rejected_views']} views given up without two pseudo VPs")
        for split in B.SPLITS:
            for rec in load_official_list(folder / f"gsv_{split}.csv", image_size=(w, h)):
                rec.meta.update(scene=scenes[Path(rec.name).parts[1]], size=f"{w}x{h}")
                records.append(rec)
    return records


def evaluate_method(fn, records) -> E.EvalResult:
    preds, times = [], []
    for rec in records:
        img = rec.load_image()
        t = time.perf_counter()
        preds.append(fn(img, rec))
        times.append(time.perf_counter() - t)
    res = E.evaluate_predictions(preds, records, times)
    for row, pred, rec in zip(res.rows, preds, records):
        row.update(scene=rec.meta["scene"], size=rec.meta["size"], image=str(rec.image_path))
    return res


def confidence_ranking(name: str, res: E.EvalResult) -> str:
    """Horizon AUC of all crops, of the half with the highest ``confidence`` and of the other half
    (ties broken by the crops' order, stably), and the median up error of each half."""
    conf = np.array([r["confidence"] for r in res.rows], dtype=float)
    err, up = res.column("horizon_error"), res.column("up_error_deg")
    order = np.argsort(-conf, kind="stable")
    top, rest = order[: len(order) // 2], order[len(order) // 2:]
    return (f"confidence ranking ({name}): horizon AUC all {M.horizon_auc(err) * 100:.1f}%, the 50% most confident "
            f"{M.horizon_auc(err[top]) * 100:.1f}% (median up error {np.median(up[top]):.2f}°), the other 50% "
            f"{M.horizon_auc(err[rest]) * 100:.1f}% ({np.median(up[rest]):.2f}°); confidence median {np.median(conf):.2f}")


def table(results: dict, groups: dict) -> list[str]:
    lines = ["| method | subset | n | horizon AUC % [95% interval] | up ° median / mean | pitch ° median | roll ° median | FoV ° median / mean | ms / image (median) |",
             "|---|---|---|---|---|---|---|---|---|"]
    for gname, sel in groups.items():
        for mname, res in results.items():
            rows = [r for r, keep in zip(res.rows, sel) if keep]
            s = E.summarize(rows)
            lo, hi = s["horizon_auc_interval"]
            fov = "given" if "lu" in mname or "true focal" in mname else f"{s['fov_error_deg']['median']:.2f} / {s['fov_error_deg']['mean']:.2f}"
            lines.append(f"| {mname} | {gname} | {s['n']} | {s['horizon_auc'] * 100:.1f} [{lo * 100:.1f}, {hi * 100:.1f}] | "
                         f"{s['up_error_deg']['median']:.2f} / {s['up_error_deg']['mean']:.2f} | {s['pitch_error_deg']['median']:.2f} | "
                         f"{s['roll_error_deg']['median']:.2f} | {fov} | {s['time_s']['median'] * 1000:.1f} |")
    return lines


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--crops-per-pano", type=int, default=4, help="crops per panorama and size")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=Path("/tmp/ctrlc_crop_bench"))
    parser.add_argument("--lu-python", default="/tmp/luvenv/bin/python")
    parser.add_argument("--no-lu", action="store_true")
    parser.add_argument("--json", type=Path)
    parser.add_argument("--baseline-src", type=Path, help="folder with another version's ctrlc_core: its estimator beside ours")
    args = parser.parse_args()
    pano_dir = shared_data_dir() / "panoramas"
    if not (pano_dir / "MANIFEST.tsv").exists():
        raise SystemExit(f"panoramas not found at {pano_dir}")
    records = build_crops(pano_dir, args.out, args.crops_per_pano, args.seed)

    results = {"ours": evaluate_method(lambda img, rec: C.estimate(img, seed=args.seed), records)}
    if hasattr(C, "estimate") and "focal_px" in C.estimate.__code__.co_varnames:
        results["ours, true focal"] = evaluate_method(lambda img, rec: C.estimate(img, seed=args.seed, focal_px=rec.focal_px), records)
    if args.baseline_src:
        preds = baseline_predictions(args.baseline_src, [r.image_path for r in records], args.seed)
        res = E.evaluate_predictions(preds, records, [p["time_s"] for p in preds])
        for row, rec in zip(res.rows, records):
            row.update(scene=rec.meta["scene"], size=rec.meta["size"], image=str(rec.image_path), confidence=None)
        results[f"baseline ({args.baseline_src.name})"] = res
    lu_cv = None
    if not args.no_lu:
        if not Path(args.lu_python).exists():
            raise SystemExit(f"{args.lu_python} not found: set up the lu-vp-detect venv (bench/bench_lu_vp.py) or pass --no-lu")
        jobs = [{"path": str(r.image_path), "focal": r.focal_px, "pp": [r.width / 2.0, r.height / 2.0], "seed": args.seed,
                 "length_thresh": 30.0, "repeats": 1} for r in records]
        lu = run_lu(args.lu_python, jobs)
        lu_cv = lu["opencv"]
        preds = [lu_prediction(res["vps"], r.focal_px, job["pp"], r.width, r.height, r.vfov) for res, r, job in zip(lu["results"], records, jobs)]
        res = E.evaluate_predictions(preds, records, [x["time_s"] for x in lu["results"]])
        for row, rec in zip(res.rows, records):
            row.update(scene=rec.meta["scene"], size=rec.meta["size"], image=str(rec.image_path), confidence=None)
        results["lu-vp-detect (true focal)"] = res

    scenes = sorted({r.meta["scene"] for r in records})
    groups = {"all": [True] * len(records)}
    groups.update({s: [r.meta["scene"] == s for r in records] for s in scenes})
    groups.update({sz: [r.meta["size"] == sz for r in records] for sz in sorted({r.meta["size"] for r in records})})
    print(f"panorama crops (GSV protocol), {len(records)} images; seed {args.seed}; {datetime.datetime.now():%Y-%m-%d %H:%M}")
    print(f"machine: {machine()}" + (f"; lu-vp-detect venv OpenCV {lu_cv}" if lu_cv else ""))
    print()
    print("\n".join(table(results, groups)))
    for name, res in results.items():
        print(f"{name}: status {res.summary['status']}")
    print()
    for name in ("ours", "ours, true focal"):
        if name in results:
            print(confidence_ranking(name, results[name]))
    if args.json:
        args.json.write_text(json.dumps({k: v.rows for k, v in results.items()}, default=float))


if __name__ == "__main__":
    main()
