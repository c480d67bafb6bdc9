"""Speed of the classical estimator beside lu-vp-detect on the 51 York Urban 640x480 photos.

    PYTHONPATH=. .venv/bin/python bench/speed_vs_lu.py [--repeats 5] [--lu-python /tmp/luvenv/bin/python]
        [--baseline-src DIR]

Order A-B-A in one run: ours, lu-vp-detect (GT focal, its own LSD; in its venv, see
``bench/bench_lu_vp.py``), ours again, so that a change of the machine's load shows as a difference
between the two passes of ours. Per image the median of ``--repeats`` calls, then the median and
90th percentile over the images, of the wall time and of the process CPU time (``time.process_time``,
all threads of the process: on a shared machine it is the less load-dependent of the two). Ours
is the whole ``classical.estimate`` on the decoded image (grayscale conversion and LSD included);
lu's is its ``find_vps`` (LSD included). Decoding is not timed for either. With ``--baseline-src DIR`` (a folder holding another version's
``ctrlc_core``, e.g. ``git archive <commit> ctrlc_core | tar -x -C DIR``) that version's
``classical.estimate`` is timed too, in a subprocess of this Python, between lu and the second pass,
and then, in this process, the two versions' ``estimate_from_lines`` alone (same LSD segments),
interleaved image by image, CPU time: the comparison least disturbed by the load.
"""

from __future__ import annotations

import argparse
import datetime
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import machine, shared_data_dir  # noqa: E402
from bench_lu_vp import run_lu  # noqa: E402

from ctrlc_core import classical as C  # noqa: E402
from ctrlc_core.data.formats import read_york_urban_csv  # noqa: E402
from ctrlc_core.imageio import read_rgb  # noqa: E402



def time_ours(images: list, repeats: int) -> np.ndarray:
    out = []
    for img in images:
        wall, cpu = [], []
        for _ in range(repeats):
            t, c = time.perf_counter(), time.process_time()
            C.estimate(img, seed=0)
            wall.append(time.perf_counter() - t)
            cpu.append(time.process_time() - c)
        out.append([np.median(wall), np.median(cpu)])
    return np.array(out)


OURS_TIMER = r"""
import json, sys, time
sys.path.insert(0, sys.argv[3])
import numpy as np
from ctrlc_core import classical as C
from ctrlc_core.imageio import read_rgb
jobs = json.load(open(sys.argv[1]))
images = [read_rgb(j["path"]) for j in jobs]
for img in images[:3]:
    C.estimate(img, seed=0)
out = []
for img, job in zip(images, jobs):
    wall, cpu = [], []
    for r in range(job["repeats"]):
        t, c = time.perf_counter(), time.process_time()
        C.estimate(img, seed=0)
        wall.append(time.perf_counter() - t)
        cpu.append(time.process_time() - c)
    out.append([float(np.median(wall)), float(np.median(cpu))])
json.dump(out, open(sys.argv[2], "w"))
"""


def time_subprocess(python: str, script_text: str, jobs: list, *extra: str) -> np.ndarray:
    with tempfile.TemporaryDirectory() as tmp:
        script, inp, outp = Path(tmp) / "timer.py", Path(tmp) / "in.json", Path(tmp) / "out.json"
        script.write_text(script_text)
        inp.write_text(json.dumps(jobs))
        subprocess.run([python, str(script), str(inp), str(outp), *extra], check=True)
        return np.array(json.loads(outp.read_text()))


def load_as(name: str, src: Path):
    """Import the package ``src/ctrlc_core`` under another top-level ``name`` (its imports are relative)."""
    import importlib.util

    spec = importlib.util.spec_from_file_location(name, src / "ctrlc_core" / "__init__.py",
                                                  submodule_search_locations=[str(src / "ctrlc_core")])
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    spec.loader.exec_module(module)
    return module


def interleaved_estimator_cpu(src: Path, images: list, repeats: int) -> tuple[float, float]:
    """Median CPU ms of this version's and ``src``'s ``estimate_from_lines`` on the same segments."""
    import importlib

    from ctrlc_core import lines as L

    load_as("ctrlc_baseline", src)
    base_c, base_l = importlib.import_module("ctrlc_baseline.classical"), importlib.import_module("ctrlc_baseline.lines")
    ours, theirs = [], []
    for img in images:
        ls = L.extract_lines(img)
        bls = base_l.LineSet.from_segments_px(ls.segments_px, ls.width, ls.height)
        for _ in range(repeats):
            c = time.process_time()
            C.estimate_from_lines(ls, seed=0)
            ours.append(time.process_time() - c)
            c = time.process_time()
            base_c.estimate_from_lines(bls, seed=0)
            theirs.append(time.process_time() - c)
    return float(np.median(ours) * 1000), float(np.median(theirs) * 1000)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--lu-python", default="/tmp/luvenv/bin/python")
    parser.add_argument("--baseline-src", type=Path, help="folder with another version's ctrlc_core to time beside")
    args = parser.parse_args()
    yud = read_york_urban_csv(shared_data_dir() / "yud_train" / "gt.csv")
    if not Path(args.lu_python).exists():
        raise SystemExit(f"{args.lu_python} not found: set up the lu-vp-detect venv (bench/bench_lu_vp.py)")
    images = [read_rgb(r.image_path) for r in yud]
    for img in images[:3]:  # warm-up (imports, first LSD)
        C.estimate(img, seed=0)
    jobs = [{"path": str(r.image_path), "focal": r.focal_px, "pp": [r.width / 2.0, r.height / 2.0], "repeats": args.repeats,
             "seed": 0, "length_thresh": 30.0} for r in yud]
    runs = [("ours (classical, nothing given), pass 1", time_ours(images, args.repeats))]
    lu = run_lu(args.lu_python, jobs)["results"]
    runs.append(("lu-vp-detect (GT focal)", np.array([[x["time_s"], x["cpu_s"]] for x in lu])))
    if args.baseline_src:
        runs.append((f"baseline estimator from {args.baseline_src}", time_subprocess(sys.executable, OURS_TIMER, jobs, str(args.baseline_src))))
    runs.append(("ours (classical, nothing given), pass 2", time_ours(images, args.repeats)))
    print(f"York Urban train (51 images, 640x480), {args.repeats} calls per image; {datetime.datetime.now():%Y-%m-%d %H:%M}")
    print(f"machine: {machine()}")
    print()
    print("| method | wall ms median | wall ms p90 | CPU ms median | CPU ms p90 |")
    print("|---|---|---|---|---|")
    for name, t in runs:
        ms = t * 1000
        print(f"| {name} | {np.median(ms[:, 0]):.1f} | {np.percentile(ms[:, 0], 90):.1f} | {np.median(ms[:, 1]):.1f} | {np.percentile(ms[:, 1], 90):.1f} |")
    if args.baseline_src:
        a, b = interleaved_estimator_cpu(args.baseline_src, images, args.repeats)
        print(f"\nestimate_from_lines alone (LSD excluded), interleaved, CPU ms median: this version {a:.2f}, {args.baseline_src} {b:.2f}")


if __name__ == "__main__":
    main()
