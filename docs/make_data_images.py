"""Regenerate the example images of docs/DATA.md (docs/images/data_*.jpg).

    .venv/bin/python docs/make_data_images.py

Three synthetic scenes and three crops of the shared real panoramas ($CTRLC_SHARED_DATA, default
../shared/data), each with its ground-truth horizon and zenith VP (a marker, or an arrow from the
centre towards it when it is outside the image), plus one scene with its ground-truth edges
coloured by VP.
"""

from __future__ import annotations

import os
from pathlib import Path

import cv2
import numpy as np

from ctrlc_core import camera
from ctrlc_core.data.panorama import perspective_from_equirect
from ctrlc_core.data.synthetic import render_scene
from ctrlc_viz import colors, overlay

HERE = Path(__file__).resolve().parent
OUT = HERE / "images"
SHARED = Path(os.environ.get("CTRLC_SHARED_DATA", HERE.parents[1] / "shared" / "data"))
PANOS = [  # outdoor man-made scenes of the shared set, with the view of each
    ("pchen66__panolens.js__example_asset_textures_equirectangular_building.jpg", 62, 12, -8, 40),
    ("KhronosGroup__glTF-Sample-Environments__papermill.jpg", 55, 10, 6, -90),
    ("googlearchive__vrview__examples_gallery_petra.jpg", 70, 20, 14, -100),
]


def annotate(image_rgb: np.ndarray, geo: camera.CameraGeometry, title: str) -> np.ndarray:
    out = overlay.draw_polyline(image_rgb, geo.horizon_px, colors.HORIZON, 2)
    point, direction = camera.vp_to_pixels(geo.zenith_vp, geo.width, geo.height)
    out = overlay.draw_point_or_direction(out, point, direction, colors.ZENITH_DIRECTION, "zenith VP")
    return overlay.draw_legend(out, [(title, (255, 255, 255)), ("GT horizon", colors.HORIZON)])


def save(name: str, image_rgb: np.ndarray) -> None:
    path = OUT / name
    cv2.imwrite(str(path), cv2.cvtColor(image_rgb, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, 88])
    print(f"{path.relative_to(HERE.parent)}: {image_rgb.shape[1]}x{image_rgb.shape[0]}, {path.stat().st_size // 1024} KB")


def main() -> None:
    OUT.mkdir(exist_ok=True)
    for k, (seed, size) in enumerate([(11, (512, 512)), (4, (640, 480)), (16, (480, 640))]):
        s = render_scene(seed, *size)
        d = np.degrees
        save(f"data_synthetic_{k}.jpg", annotate(s.image, s.camera, f"seed {seed}: pitch {d(s.pitch):.1f}, roll {d(s.roll):.1f}, FoV {d(s.vfov):.1f}"))
    s = render_scene(4, 640, 480)
    edge_colors = {0: colors.ZENITH, 1: colors.HORIZONTAL_1, 2: colors.HORIZONTAL_2, -1: colors.NEGATIVE}
    rgb = np.array([edge_colors[int(i)] for i in s.edge_vp_index], np.uint8).reshape(-1, 3)
    drawn = overlay.draw_segments(s.image // 2 + 64, s.edges_px, rgb, 2)
    save("data_synthetic_edges.jpg", overlay.draw_legend(drawn, [
        ("vertical (zenith)", colors.ZENITH), ("world x", colors.HORIZONTAL_1), ("world z", colors.HORIZONTAL_2), ("no VP", colors.NEGATIVE)]))
    root = SHARED / "panoramas"
    if not root.is_dir():
        print(f"no shared panoramas at {root}: real crops not made")
        return
    for k, (name, fov, pitch, roll, yaw) in enumerate(PANOS):
        pano = cv2.cvtColor(cv2.imread(str(root / name)), cv2.COLOR_BGR2RGB)
        view, geo = perspective_from_equirect(pano, 512, 384, np.radians(fov), np.radians(pitch), np.radians(roll), np.radians(yaw))
        save(f"data_pano_crop_{k}.jpg", annotate(view, geo, f"pitch {pitch}, roll {roll}, FoV {fov}, yaw {yaw}"))


if __name__ == "__main__":
    main()
