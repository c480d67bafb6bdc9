"""Peer benchmark: our classical estimator against lu-vp-detect (Lu et al. WACV 2017, MIT) on York Urban.

lu-vp-detect needs OpenCV < 5 (its LSD parsing breaks on OpenCV 5.x), so it runs in its own small
venv as a subprocess that writes JSON; both methods are then scored here with the same code
(``ctrlc_core.evaluate``). Set that venv up once:

    python3 -m venv /tmp/luvenv
    /tmp/luvenv/bin/pip install numpy scipy "opencv-python-headless<5"
    /tmp/luvenv/bin/pip install --no-deps lu-vp-detect

then run

    .venv/bin/python bench/bench_lu_vp.py [--lu-python /tmp/luvenv/bin/python] [--seed 0]

lu-vp-detect requires the focal length: it gets the GT focal (674.9 px), and either the image
centre (what our estimator assumes) or the GT principal point as its principal point; both are
reported. Our estimator gets neither (and, in a second row, the GT focal alone:
``classical.estimate(..., focal_px=f)``, rotation only, not timed). From lu's three orthogonal 3-D VP directions: the zenith is
the one closest to the camera's vertical (largest |d_y|); the horizon is its polar under lu's
intrinsics (the same line as the one through its two horizontal VPs, since its triple is exactly
orthogonal); FoV is the GT one it was given (so its FoV error is 0 by construction and not shown).
Time per image: ours is the whole ``classical.estimate`` (LSD included); lu's is its ``find_vps``
(its own LSD included), measured inside the subprocess; per image the median of ``--repeats``
calls, then the median over the images; same machine, one run, the two methods one after the other.
"""

from __future__ import annotations

import argparse
import datetime
import json
import subprocess
import sys
import tempfile
from pathlib import Path
from types import SimpleNamespace

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import baseline_predictions, machine, shared_data_dir  # noqa: E402

from ctrlc_core import camera  # noqa: E402
from ctrlc_core import classical as C  # noqa: E402
from ctrlc_core import evaluate as E  # noqa: E402
from ctrlc_core.data.formats import read_york_urban_csv  # noqa: E402

LU_SCRIPT = r"""
import json, sys, time
import cv2, numpy as np
from lu_vp_detect import VPDetection
jobs = json.load(open(sys.argv[1]))
out = []
for job in jobs:
    img = cv2.imread(job["path"], cv2.IMREAD_COLOR)
    times, cpu = [], []
    for r in range(job["repeats"]):
        det = VPDetection(length_thresh=job["length_thresh"], principal_point=job["pp"], focal_length=job["focal"], seed=job["seed"])
        t, c = time.perf_counter(), time.process_time()
        try:
            v = np.asarray(det.find_vps(img), dtype=float).tolist()
        except Exception as err:  # e.g. too few segments; scored as an upright camera
            v = None
        times.append(time.perf_counter() - t)
        cpu.append(time.process_time() - c)
        if r == 0:
            vps = v
    out.append({"vps": vps, "time_s": float(np.median(times)), "cpu_s": float(np.median(cpu))})
json.dump({"opencv": cv2.__version__, "results": out}, open(sys.argv[2], "w"))
"""


def lu_prediction(vps_dirs: np.ndarray, focal_px: float, pp_px, width: int, height: int, vfov: float):
    """lu's (3, 3) unit directions (camera frame, x right, y down) -> our prediction fields; None
    (lu raised, e.g. with too few segments) -> an upright camera, as our estimator's fallback."""
    status = "lu"
    if vps_dirs is None or not np.isfinite(vps_dirs).all():
        vps_dirs, status = np.eye(3), "lu_failed"
    d = np.asarray(vps_dirs, dtype=np.float64).reshape(3, 3)
    k_px = camera.intrinsics_px(focal_px, width, height, pp_px[0], pp_px[1])
    k_n = camera.normalization_matrix(width, height) @ k_px
    z = d[int(np.argmax(np.abs(d[:, 1])))]
    zenith = camera.unit(k_n @ z)
    horizon = camera.horizon_from_zenith_vp(zenith, k_n)
    up = camera.orient_up(z)
    pitch, roll = camera.pitch_roll_from_up(up)
    return SimpleNamespace(zenith_vp=zenith, horizon=horizon, vfov=vfov, pitch=float(pitch), roll=float(roll), status=status)


def run_lu(lu_python: str, jobs: list) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        script, inp, outp = Path(tmp) / "lu.py", Path(tmp) / "in.json", Path(tmp) / "out.json"
        script.write_text(LU_SCRIPT)
        inp.write_text(json.dumps(jobs))
        subprocess.run([lu_python, str(script), str(inp), str(outp)], check=True)
        return json.loads(outp.read_text())


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--lu-python", default="/tmp/luvenv/bin/python")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--repeats", type=int, default=3, help="calls per image for each method; the median time is kept")
    parser.add_argument("--length-thresh", type=float, default=30.0, help="lu-vp-detect's minimum segment length (its default)")
    parser.add_argument("--baseline-src", type=Path, help="folder with another version's ctrlc_core: its estimator beside ours (one call per image)")
    args = parser.parse_args()
    gt = shared_data_dir() / "yud_train" / "gt.csv"
    if not gt.exists():
        raise SystemExit(f"York Urban data not found at {gt}")
    if not Path(args.lu_python).exists():
        raise SystemExit(f"{args.lu_python} not found: set up the lu-vp-detect venv (see this script's docstring)")
    yud = read_york_urban_csv(gt)
    records = E.records_from_york_urban(yud)

    ours = E.evaluate(lambda img: C.estimate(img, seed=args.seed), records, repeats=args.repeats)
    results = {"ours (classical, no K given)": ours}
    results["ours (classical, GT focal given)"] = E.evaluate_predictions(
        [C.estimate(rec.load_image(), seed=args.seed, focal_px=r.focal_px) for rec, r in zip(records, yud)], records)
    if args.baseline_src:
        preds = baseline_predictions(args.baseline_src, [r.image_path for r in yud], args.seed)
        results[f"baseline ({args.baseline_src.name}, no K given)"] = E.evaluate_predictions(preds, records, [p["time_s"] for p in preds])
    for label, pp_of in (("centre pp", lambda r: [r.width / 2.0, r.height / 2.0]), ("GT pp", lambda r: [float(r.K[0, 2]), float(r.K[1, 2])])):
        jobs = [{"path": str(r.image_path), "focal": r.focal_px, "pp": pp_of(r), "seed": args.seed, "length_thresh": args.length_thresh, "repeats": args.repeats} for r in yud]
        lu = run_lu(args.lu_python, jobs)
        preds = [lu_prediction(res["vps"], r.focal_px, job["pp"], r.width, r.height, r.vfov) for res, r, job in zip(lu["results"], yud, jobs)]
        results[f"lu-vp-detect (GT focal, {label})"] = E.evaluate_predictions(preds, records, [res["time_s"] for res in lu["results"]])
        lu_cv = lu["opencv"]

    print(f"York Urban train (51 images, 640x480); seed {args.seed}; {datetime.datetime.now():%Y-%m-%d %H:%M}")
    print(f"machine: {machine()}; lu-vp-detect venv OpenCV {lu_cv}")
    print()
    print("| method | horizon AUC % (a) plane orthogonal to the gt.csv zenith | (b) line through the gt_nonorthogonal.csv horizontal VPs | "
          "zenith ° mean / median | up ° mean / median | pitch ° mean / median | roll ° mean / median | ms / image (median) |")
    print("|---|---|---|---|---|---|---|---|")
    for name, res in results.items():
        s = res.summary
        mm = lambda k: f"{s[k]['mean']:.2f} / {s[k]['median']:.2f}"  # noqa: E731
        t = s["time_s"]["median"] * 1000
        print(f"| {name} | {s['horizon_auc'] * 100:.2f} | {s.get('horizon_auc_nonorthogonal', float('nan')) * 100:.2f} | {mm('zenith_error_deg')} | "
              f"{mm('up_error_deg')} | {mm('pitch_error_deg')} | {mm('roll_error_deg')} | {'not timed' if t != t else f'{t:.1f}'} |")
    s = ours.summary
    print(f"\nours: FoV error mean {s['fov_error_deg']['mean']:.2f}°, median {s['fov_error_deg']['median']:.2f}° (lu was given the GT focal); status {s['status']}")


if __name__ == "__main__":
    main()
