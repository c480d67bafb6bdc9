"""Start-up of the ``ctrlc`` command, process start included: median of ``--repeats`` runs each of

* ``ctrlc --help``;
* ``ctrlc calibrate IMG --method classical`` on one 640x480 image (the demo scene);
* ``ctrlc calibrate IMG`` (the network route with the shipped weights), for scale.

    .venv/bin/python bench/bench_startup.py                       # this checkout
    .venv/bin/python bench/bench_startup.py --repo /tmp/before    # another checkout (e.g. a git worktree of an
                                                                  # older commit), run by the same interpreter

Each command runs as ``python -m apps.cli ...`` with the checkout as the working directory, so the
checkout's own packages are imported. Also reports which heavy modules the classical route loads.
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import tempfile
import time
from datetime import datetime
from pathlib import Path

from _common import REPO, machine

HEAVY = ("torch", "torchvision", "rerun", "viser", "matplotlib")


def timed(cmd: list[str], cwd: Path, repeats: int) -> tuple[float, list[float]]:
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        r = subprocess.run(cmd, cwd=cwd, capture_output=True, text=True)
        times.append(time.perf_counter() - t)
        if r.returncode != 0:
            raise SystemExit(f"{' '.join(cmd)} failed ({r.returncode}): {r.stderr.strip()[-300:]}")
    return statistics.median(times), times


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repo", type=Path, default=REPO, help="the checkout to time (default: this one)")
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args()
    repo = args.repo.resolve()
    sys.path.insert(0, str(REPO))
    import cv2

    from ctrlc_core.data.demo_scene import load_demo_scene

    img = Path(tempfile.mkdtemp(prefix="ctrlc_startup_")) / "scene_640x480.png"
    cv2.imwrite(str(img), load_demo_scene().image[:, :, ::-1])
    py = [sys.executable, "-m", "apps.cli"]
    print(f"# {datetime.now().strftime('%Y-%m-%d %H:%M')}  {machine()}")
    print(f"# checkout {repo} ({subprocess.run(['git', 'rev-parse', '--short', 'HEAD'], cwd=repo, capture_output=True, text=True).stdout.strip()})"
          f", median of {args.repeats}, process start included")
    for label, cmd in (("ctrlc --help", py + ["--help"]),
                       ("ctrlc calibrate IMG --method classical", py + ["calibrate", str(img), "--method", "classical"]),
                       ("ctrlc calibrate IMG (shipped network)", py + ["calibrate", str(img)])):
        med, times = timed(cmd, repo, args.repeats)
        print(f"{label:42s} {med:6.2f} s   (runs: {', '.join(f'{t:.2f}' for t in times)})")
    probe = ("import sys, runpy; sys.argv = ['ctrlc', 'calibrate', %r, '--method', 'classical']\n"
             "try:\n    runpy.run_module('apps.cli', run_name='__main__')\nexcept SystemExit:\n    pass\n"
             "print(' '.join(m for m in %r if m in sys.modules) or 'none', file=sys.stderr)") % (str(img), HEAVY)
    loaded = subprocess.run([sys.executable, "-c", probe], cwd=repo, capture_output=True, text=True).stderr.strip().splitlines()
    print(f"heavy modules the classical route imports: {loaded[-1] if loaded else '?'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
