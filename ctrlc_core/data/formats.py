"""Readers for ground-truth files of public datasets, converted to the project's conventions.

Each record says which ground truth it carries; conversions go through ``ctrlc_core.camera``.
"""

from __future__ import annotations

import csv
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .. import camera

# York Urban directions live in a y-up camera frame; ours is y-down.
_YUD_TO_CAMERA = np.array([1.0, -1.0, 1.0])


@dataclass(frozen=True)
class YorkUrbanRecord:
    """One York Urban image: pixel intrinsics ``K`` (3, 3) with the true principal point, and unit
    3-D directions in OUR camera frame (x right, y down, z forward): ``zenith_dir`` (3,) and
    ``horizontal_dirs`` (2, 3), an exactly orthogonal Manhattan triple."""

    name: str
    image_path: Path
    width: int
    height: int
    K: np.ndarray
    zenith_dir: np.ndarray
    horizontal_dirs: np.ndarray

    @property
    def focal_px(self) -> float:
        return float(self.K[0, 0])

    @property
    def _pixel_to_normalized(self) -> np.ndarray:
        return camera.normalization_matrix(self.width, self.height)

    def point_from_direction(self, direction: np.ndarray) -> np.ndarray:
        """(..., 3) camera directions -> (..., 3) unit homogeneous VPs in normalized coordinates."""
        return camera.unit(np.asarray(direction) @ (self._pixel_to_normalized @ self.K).T)

    def direction_from_point(self, point: np.ndarray) -> np.ndarray:
        """(..., 3) homogeneous normalized points -> (..., 3) unit camera directions (sign arbitrary)."""
        back = np.linalg.inv(self._pixel_to_normalized @ self.K)
        return camera.unit(np.asarray(point) @ back.T)

    @property
    def zenith_vp(self) -> np.ndarray:
        return self.point_from_direction(self.zenith_dir)

    @property
    def horizontal_vps(self) -> np.ndarray:
        return self.point_from_direction(self.horizontal_dirs)

    @property
    def horizon(self) -> np.ndarray:
        """The image of the plane orthogonal to the zenith, built from zenith plus intrinsics."""
        k_n = self._pixel_to_normalized @ self.K
        return camera.horizon_from_zenith_vp(self.zenith_vp, k_n)

    @property
    def up(self) -> np.ndarray:
        return camera.orient_up(self.zenith_dir)

    @property
    def vfov(self) -> float:
        return float(camera.vfov_from_focal_px(self.focal_px, self.height))


def read_york_urban_csv(gt_csv: str | Path, image_dir: str | Path | None = None) -> list[YorkUrbanRecord]:
    """Read ``gt.csv`` of the York Urban subset (columns documented in its README).

    Images are looked up as ``<image_dir>/<name>.jpg`` (default: ``images/`` beside the CSV).
    """
    gt_csv = Path(gt_csv)
    image_dir = Path(image_dir) if image_dir is not None else gt_csv.parent / "images"
    records = []
    with open(gt_csv, newline="") as fh:
        for row in csv.DictReader(fh):
            f, cx, cy = float(row["focal_px"]), float(row["cx"]), float(row["cy"])
            vec = lambda key: np.array([float(row[f"{key}_{a}"]) for a in "xyz"]) * _YUD_TO_CAMERA
            records.append(
                YorkUrbanRecord(
                    name=row["name"],
                    image_path=image_dir / f"{row['name']}.jpg",
                    width=int(row["width"]),
                    height=int(row["height"]),
                    K=camera.intrinsics_px(f, int(row["width"]), int(row["height"]), cx, cy),
                    zenith_dir=camera.unit(vec("zenith")),
                    horizontal_dirs=camera.unit(np.stack([vec("hvp1"), vec("hvp2")])),
                )
            )
    return records


@dataclass(frozen=True)
class OfficialListRow:
    """One row of an official CTRL-C GSV/SUN360 list (no header): image and line-file paths, FoV
    (deg), pitch (deg), roll (deg), focal (px) and two pseudo horizontal VPs (2, 2) in pixels."""

    image: str
    line_file: str
    vfov_deg: float
    pitch_deg: float
    roll_deg: float
    focal_px: float
    pseudo_vps_px: np.ndarray

    def camera(self, width: int, height: int) -> camera.CameraGeometry:
        return camera.CameraGeometry.from_focal_px(width, height, np.radians(self.pitch_deg), np.radians(self.roll_deg), self.focal_px)


def read_official_list(path: str | Path) -> list[OfficialListRow]:
    """Read an official CTRL-C list such as ``gsv_test_20210313.csv``."""
    rows = []
    with open(path, newline="") as fh:
        for n, row in enumerate(csv.reader(fh), start=1):
            if not row:
                continue
            if len(row) < 10:
                raise ValueError(f"{path}:{n}: expected 10 columns, got {len(row)}")
            v = [float(x) for x in row[2:10]]
            rows.append(OfficialListRow(row[0], row[1], v[0], v[1], v[2], v[3], np.array(v[4:8]).reshape(2, 2)))
    return rows
