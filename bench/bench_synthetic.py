"""Speed of the synthetic scene renderer on one thread: median time per image and images/s.

    .venv/bin/python bench/bench_synthetic.py [--n 100] [--size 512 512] [--no-clutter]
"""

from __future__ import annotations

import argparse
import os
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")

import cv2  # noqa: E402
import numpy as np  # noqa: E402

from ctrlc_core.data.synthetic import render_scene  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=100, help="number of scenes (seeds 0..n-1)")
    ap.add_argument("--size", type=int, nargs=2, default=(512, 512), metavar=("W", "H"))
    ap.add_argument("--no-clutter", action="store_true")
    args = ap.parse_args()
    cv2.setNumThreads(1)
    w, h = args.size
    render_scene(10_000, w, h)  # warm-up: builds the cached noise tile
    wall, cpu, edges = [], [], []
    for seed in range(args.n):
        t0, c0 = time.perf_counter(), time.process_time()
        scene = render_scene(seed, w, h, clutter=not args.no_clutter)
        wall.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
        edges.append(len(scene.edges_px))
    wall, cpu = np.array(wall), np.array(cpu)
    print(f"synthetic scenes {w}x{h}, clutter={not args.no_clutter}, {args.n} seeds, 1 thread")
    for name, t in (("wall", wall), ("cpu", cpu)):  # cpu time is less disturbed by other load
        med = float(np.median(t))
        print(f"{name}: median {med * 1e3:.1f} ms/image ({1.0 / med:.1f} images/s); mean {t.mean() * 1e3:.1f} ms; "
              f"p90 {np.percentile(t, 90) * 1e3:.1f} ms")
    print(f"edges/image: median {int(np.median(edges))}, min {int(np.min(edges))}")


if __name__ == "__main__":
    main()
