"""The embedded default scene: a rendered Manhattan street (ours to ship) with exact ground truth.

``ctrlc_core/assets/demo_scene.png`` and ``demo_scene.json`` are made by ``write_demo_scene``
from the synthetic renderer with a fixed seed and camera, so the demo needs no download and no
third-party image.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from .. import camera

ASSET_DIR = Path(__file__).resolve().parents[1] / "assets"  # ctrlc_core/assets (package data)
DEMO_SEED = 2
DEMO_CAMERA = dict(width=640, height=480, pitch_deg=8.0, roll_deg=-4.0, vfov_deg=58.0, yaw_deg=40.0)


@dataclass(frozen=True)
class DemoScene:
    """image (H, W, 3) uint8 RGB; camera: exact GT; true_horizontal_vps (2, 3) normalized homogeneous."""

    image: np.ndarray
    camera: camera.CameraGeometry
    true_horizontal_vps: np.ndarray
    source: str


def load_demo_scene(asset_dir: Path = ASSET_DIR) -> DemoScene:
    meta = json.loads((asset_dir / "demo_scene.json").read_text())
    image = cv2.imread(str(asset_dir / "demo_scene.png"), cv2.IMREAD_COLOR)
    if image is None:
        raise FileNotFoundError(f"demo scene image missing in {asset_dir}")
    cam = camera.CameraGeometry.from_degrees(meta["width"], meta["height"], meta["pitch_deg"], meta["roll_deg"], meta["vfov_deg"])
    return DemoScene(image[:, :, ::-1].copy(), cam, np.array(meta["true_horizontal_vps"]), meta["source"])


def write_demo_scene(asset_dir: Path = ASSET_DIR) -> Path:
    """Render the demo scene and write its PNG and JSON ground truth."""
    from .synthetic import render_scene

    c = DEMO_CAMERA
    scene = render_scene(
        seed=DEMO_SEED, width=c["width"], height=c["height"],
        pitch=np.radians(c["pitch_deg"]), roll=np.radians(c["roll_deg"]), vfov=np.radians(c["vfov_deg"]), yaw=np.radians(c["yaw_deg"]),
    )
    asset_dir.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(asset_dir / "demo_scene.png"), scene.image[:, :, ::-1])
    meta = dict(
        c, seed=DEMO_SEED, true_horizontal_vps=np.asarray(scene.horizontal_vps).tolist(),
        source=f"ctrlc_core.data.synthetic.render_scene(seed={DEMO_SEED}), rendered by this project",
    )
    (asset_dir / "demo_scene.json").write_text(json.dumps(meta, indent=2) + "\n")
    return asset_dir / "demo_scene.png"
