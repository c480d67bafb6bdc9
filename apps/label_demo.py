"""Run the label pipeline on one image and write a PNG overlay.

    python -m apps.label_demo                      # the embedded demo scene
    python -m apps.label_demo --image photo.jpg --pitch-deg 5 --roll-deg -2 --vfov-deg 60

Prints every stage of the pseudo-VP trace and writes ``<out>/labels_overlay.png``: segments
coloured by label, the two pseudo horizontal VPs and the horizon.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import cv2
import numpy as np

from ctrlc_core import camera
from ctrlc_core import labels as LB
from ctrlc_core import lines as L
from ctrlc_core.demo_scene import load_demo_scene
from ctrlc_core.imageio import read_rgb
from ctrlc_viz import colors, overlay


def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description="CTRL-C label pipeline on one image, with a PNG overlay.")
    p.add_argument("--image", type=Path, help="image file (default: the embedded demo scene)")
    p.add_argument("--pitch-deg", type=float, help="ground-truth pitch of --image")
    p.add_argument("--roll-deg", type=float, help="ground-truth roll of --image")
    p.add_argument("--vfov-deg", type=float, help="ground-truth vertical FoV of --image")
    p.add_argument("--out", type=Path, default=Path("out/demo"), help="output folder")
    p.add_argument("--num-lines", type=int, default=L.DEFAULT_NUM_SAMPLES, help="length-weighted sample size (0: all LSD lines)")
    p.add_argument("--num-pairs", type=int, default=LB.DEFAULT_NUM_PAIRS)
    p.add_argument("--seed", type=int, default=0)
    return p.parse_args(argv)


def load_input(args) -> tuple[np.ndarray, camera.CameraGeometry, str]:
    if args.image is None:
        scene = load_demo_scene()
        return scene.image, scene.camera, f"embedded demo scene ({scene.source})"
    missing = [n for n in ("pitch_deg", "roll_deg", "vfov_deg") if getattr(args, n) is None]
    if missing:
        raise ValueError(f"--image needs its ground truth: missing {', '.join('--' + m.replace('_', '-') for m in missing)}")
    if not args.image.is_file():
        raise ValueError(f"image not found: {args.image}")
    image = read_rgb(args.image)  # ImageError (a ValueError) names the file
    h, w = image.shape[:2]
    if not 10 <= args.vfov_deg <= 170:
        raise ValueError(f"--vfov-deg must be in [10, 170], got {args.vfov_deg}")
    return image, camera.CameraGeometry.from_degrees(w, h, args.pitch_deg, args.roll_deg, args.vfov_deg), str(args.image)


def render_overlay(image: np.ndarray, segments_px: np.ndarray, trace: LB.PseudoVPTrace, cam: camera.CameraGeometry) -> np.ndarray:
    base = cv2.cvtColor(L.to_gray_u8(image), cv2.COLOR_GRAY2RGB) // 2 + 64  # dimmed, so colours read
    rgb = overlay.line_label_colors(trace.zenith_labels, trace.horizontal_labels, trace.first_inliers, trace.second_inliers)
    out = overlay.draw_segments(base, segments_px, rgb)
    out = overlay.draw_polyline(out, cam.horizon_px, colors.HORIZON, 2)
    for vp, col, name in ((trace.first_vp, colors.HORIZONTAL_1, "VP1"), (trace.second_vp, colors.HORIZONTAL_2, "VP2")):
        if np.all(np.isfinite(vp)):
            point, direction = camera.vp_to_pixels(vp, cam.width, cam.height)
            out = overlay.draw_point_or_direction(out, point, direction, col, name)
    point, direction = camera.vp_to_pixels(cam.zenith_vp, cam.width, cam.height)
    out = overlay.draw_point_or_direction(out, point, -direction if direction[1] > 0 else direction, colors.ZENITH_DIRECTION, "zenith")
    return overlay.draw_legend(out, [
        ("zenith lines", colors.ZENITH), ("VP1 lines", colors.HORIZONTAL_1), ("VP2 lines", colors.HORIZONTAL_2),
        ("negative", colors.NEGATIVE), ("ignored", colors.IGNORED), ("GT horizon", colors.HORIZON),
    ])


def main(argv=None) -> int:
    args = parse_args(argv)
    try:
        image, cam, source = load_input(args)
    except ValueError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    ls = L.extract_lines(image)
    if args.num_lines > 0:
        _, mask, index = L.sample_segments(ls.segments, args.num_lines, seed=args.seed)
        ls = ls.subset(index[mask])
    trace = LB.trace_labels(ls.lines, ls.lengths, cam.zenith_vp, cam.horizon, num_pairs=args.num_pairs, seed=args.seed)
    print(f"image: {source}, {cam.width}x{cam.height}")
    print(f"GT: pitch {np.degrees(cam.pitch):.2f} deg, roll {np.degrees(cam.roll):.2f} deg, vfov {np.degrees(cam.vfov):.2f} deg, focal {cam.focal_px:.1f} px")
    for line in trace.summary():
        print(line)
    args.out.mkdir(parents=True, exist_ok=True)
    path = args.out / "labels_overlay.png"
    overlay.save_png(path, render_overlay(image, ls.segments_px, trace, cam))
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
