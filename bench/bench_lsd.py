"""Median LSD time on 640x480 images (York Urban if present, else the demo scene resized).

    .venv/bin/python bench/bench_lsd.py
"""

from __future__ import annotations

import cv2
import numpy as np

from _common import machine, median_time, shared_data_dir
from ctrlc_core import lines as L


def main() -> None:
    gt = shared_data_dir() / "yud_train" / "gt.csv"
    if gt.exists():
        from ctrlc_core.data.formats import read_york_urban_csv

        images = [cv2.imread(str(r.image_path))[:, :, ::-1] for r in read_york_urban_csv(gt)]
        source = f"{len(images)} York Urban images"
    else:
        from ctrlc_core.data.demo_scene import load_demo_scene

        images = [cv2.resize(load_demo_scene().image, (640, 480))]
        source = "the demo scene resized"
    assert all(im.shape[:2] == (480, 640) for im in images)
    print(f"machine: {machine()}, OpenCV {cv2.__version__}, cv2 threads {cv2.getNumThreads()}")
    for scale in (1.0, 0.5):
        per_image = [median_time(lambda im=im: L.detect_segments_px(im, scale=scale), repeats=3, warmup=1) for im in images]
        counts = [len(L.detect_segments_px(im, scale=scale)) for im in images]
        print(f"LSD scale {scale}: median {np.median(per_image) * 1e3:.1f} ms per 640x480 image over {source} "
              f"(median {int(np.median(counts))} segments >= 10 px), grayscale conversion included")


if __name__ == "__main__":
    main()
