"""Speed of the full label trace (512 lines, default candidate count) against a plain loop.

    .venv/bin/python bench/bench_labels.py [--repeats 300]
    git show main:ctrlc_core/labels.py > /tmp/labels_main.py
    .venv/bin/python bench/bench_labels.py --baseline /tmp/labels_main.py   # another labels.py, interleaved

Lines come from LSD on a York Urban image (shared data) or, without it, the embedded demo scene,
length-weighted sampled to 512 as in training.
"""

from __future__ import annotations

import argparse
import time

import cv2
import numpy as np

from _common import machine, median_time, shared_data_dir
from ctrlc_core import labels as LB
from ctrlc_core import lines as L
from ctrlc_core.data.formats import read_york_urban_csv


def load_inputs():
    gt = shared_data_dir() / "yud_train" / "gt.csv"
    if gt.exists():
        rec = read_york_urban_csv(gt)[0]
        image = cv2.imread(str(rec.image_path))[:, :, ::-1]
        return rec.name, image, rec.zenith_vp, rec.horizon
    from ctrlc_core.data.demo_scene import load_demo_scene

    scene = load_demo_scene()
    return "demo scene", scene.image, scene.camera.zenith_vp, scene.camera.horizon


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=300)
    parser.add_argument("--reference-repeats", type=int, default=3)
    parser.add_argument("--baseline", help="a labels.py file (e.g. an older version) timed in the same run, interleaved")
    args = parser.parse_args()

    name, image, zenith_vp, horizon = load_inputs()
    ls = L.extract_lines(image)
    segs, mask, _ = L.sample_segments(ls.segments, 512, seed=0)
    lines, lengths = L.segments_to_lines(segs[mask]), L.segment_lengths(segs[mask])
    print(f"machine: {machine()}")
    print(f"input: {name}, {len(ls)} LSD segments sampled to {len(lines)} lines, {LB.DEFAULT_NUM_PAIRS} pairs")

    seeds = iter(range(10**9))
    t_vec = median_time(lambda: LB.trace_labels(lines, lengths, zenith_vp, horizon, seed=next(seeds)), args.repeats)
    tr = LB.trace_labels(lines, lengths, zenith_vp, horizon, seed=0)
    print(f"trace_labels: median {t_vec * 1e3:.2f} ms over {args.repeats} runs (status {tr.status})")

    times = []
    for _ in range(args.reference_repeats):
        t = time.perf_counter()
        first, second = LB.reference_pseudo_vps_loop(lines, lengths, horizon, tr.pair_index)
        times.append(time.perf_counter() - t)
    t_ref = float(np.median(times))
    same = np.isclose(tr.support[first], tr.support[tr.first_index]) and np.isclose(tr.second_support[second], tr.second_support[tr.second_index])
    print(f"plain per-pair Python loop (VP search only): median {t_ref * 1e3:.1f} ms over {args.reference_repeats} runs; same VPs: {bool(same)}")
    print(f"speed-up: {t_ref / t_vec:.0f}x")
    if args.baseline:
        compare(args.baseline, lines, lengths, zenith_vp, horizon, args.repeats)


def compare(path: str, lines, lengths, zenith_vp, horizon, repeats: int, rounds: int = 5) -> None:
    """This checkout's trace_labels against the one in ``path``, alternating rounds of ``repeats``."""
    import importlib.util
    import sys

    spec = importlib.util.spec_from_file_location("ctrlc_core._labels_baseline", path)
    base = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = base  # dataclasses look their module up
    spec.loader.exec_module(base)
    times = {"this checkout": [], path: []}
    for r in range(rounds):
        for name, mod in (("this checkout", LB), (path, base)):
            seeds = iter(range(r * 10**6, 10**9))
            times[name].append(median_time(lambda: mod.trace_labels(lines, lengths, zenith_vp, horizon, seed=next(seeds)), repeats))
    for name, t in times.items():
        print(f"trace_labels, {name}: interleaved rounds {', '.join(f'{x * 1e3:.2f}' for x in t)} ms "
              f"(median {np.median(t) * 1e3:.2f}, best {np.min(t) * 1e3:.2f})")


if __name__ == "__main__":
    main()
