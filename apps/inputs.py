"""The inputs of the Rerun apps, each turned into an :class:`~ctrlc_core.data.formats.ImageRecord`
with its pixels loaded: the embedded demo scene, a synthetic scene by seed, a panorama crop, an
image with its ground truth (a GT file such as York Urban's ``gt.csv``, or pitch/roll/FoV on the
command line), a plain image, and whole datasets (``--dataset``).

A :class:`Frame` says whether its geometry is ground truth. For a plain image the label stepper
needs a horizon and zenith anyway: :func:`estimate` fills them in from ``ctrlc calibrate``'s route
(the network with a checkpoint or the shipped demo weights, else classical) and marks the frame as NOT ground truth.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ctrlc_core import camera
from ctrlc_core.data.formats import DatasetFormatError, ImageRecord, load_image_folder, load_records
from ctrlc_core.demo_scene import load_demo_scene
from ctrlc_core.evaluate import record_from_camera
from ctrlc_core.imageio import ImageError, is_image_path, read_rgb

SYNTHETIC = "synthetic"


@dataclass
class Frame:
    """One input: ``record`` (image loaded, size known; zenith_vp / horizon / K / up filled in when
    known), ``source`` in words, ``truth`` = "ground truth" or a phrase saying it is an estimate;
    ``true_vps`` (k, 3) true horizontal VPs when known (synthetic scenes, York Urban)."""

    record: ImageRecord
    source: str
    truth: str | None = None
    true_vps: np.ndarray | None = None

    @property
    def image(self) -> np.ndarray:
        return self.record.image

    @property
    def is_truth(self) -> bool:
        return self.truth == "ground truth"

    @property
    def has_geometry(self) -> bool:
        return self.record.zenith_vp is not None and self.record.horizon is not None and self.record.vfov is not None

    @property
    def K_n(self) -> np.ndarray:
        return self.record.intrinsics_n

    @property
    def up(self) -> np.ndarray:
        r = self.record
        return r.up if r.up is not None else camera.up_from_zenith_vp(r.zenith_vp, camera.focal_normalized_from_vfov(r.vfov, r.width, r.height))

    @property
    def focal_px(self) -> float:
        return float(camera.focal_px_from_vfov(self.record.vfov, self.record.height))


def parse_size(text: str, option: str = "--size") -> tuple[int, int]:
    """``"640x480"`` -> (640, 480); ValueError naming ``option`` otherwise."""
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise ValueError(f"{option} must look like 640x480, got {text!r}") from None
    if not (32 <= w <= 8192 and 32 <= h <= 8192):
        raise ValueError(f"{option} must be between 32 and 8192 pixels a side, got {text}")
    return w, h


def check_degrees(pitch_deg: float, roll_deg: float, vfov_deg: float) -> None:
    if not (-89 <= pitch_deg <= 89 and -89 <= roll_deg <= 89):
        raise ValueError(f"--pitch-deg and --roll-deg must lie in [-89, 89], got {pitch_deg} and {roll_deg}")
    if not 10 <= vfov_deg <= 170:
        raise ValueError(f"--vfov-deg must be in [10, 170], got {vfov_deg}")


def demo_frame() -> Frame:
    scene = load_demo_scene()
    rec = record_from_camera("demo scene", scene.camera, image=scene.image)
    rec.horizontal_vps = scene.true_horizontal_vps
    return Frame(rec, f"embedded demo scene ({scene.source})", "ground truth", scene.true_horizontal_vps)


def synthetic_frame(seed: int, size: tuple[int, int]) -> Frame:
    from ctrlc_core.data.synthetic import render_scene

    sc = render_scene(seed=int(seed), width=size[0], height=size[1])
    rec = record_from_camera(f"synthetic {seed}", sc.camera, image=sc.image)
    rec.horizontal_vps = sc.horizontal_vps
    return Frame(rec, f"synthetic scene, seed {seed} (ctrlc_core.data.synthetic)", "ground truth", sc.horizontal_vps)


def panorama_frame(path: Path, size: tuple[int, int], pitch_deg: float, roll_deg: float, vfov_deg: float, yaw_deg: float,
                   pano=None) -> Frame:
    """A perspective crop with exact ground truth (``pano``: an ``EquirectPanorama`` already read)."""
    from ctrlc_core.data.panorama import EquirectPanorama

    check_degrees(pitch_deg, roll_deg, vfov_deg)
    pano = pano or EquirectPanorama(read_rgb(path))
    image, geo = pano.view(size[0], size[1], np.radians(vfov_deg), np.radians(pitch_deg), np.radians(roll_deg), np.radians(yaw_deg))
    rec = record_from_camera(Path(path).name, geo, image=image)
    return Frame(rec, f"panorama crop of {path}: pitch {pitch_deg:+.1f}°, roll {roll_deg:+.1f}°, vfov {vfov_deg:.1f}°, "
                      f"yaw {yaw_deg:+.1f}°", "ground truth")


def record_frame(rec: ImageRecord, fmt: str) -> Frame:
    """A loader's record with its image read (ImageError for a bad image)."""
    image = rec.load_image()
    rec.image = image
    rec.with_size(image.shape[1], image.shape[0])
    known = rec.zenith_vp is not None and rec.horizon is not None and rec.vfov is not None
    true_vps = rec.horizontal_vps if fmt == "yud" and rec.horizontal_vps is not None and len(rec.horizontal_vps) else None
    return Frame(rec, f"{rec.image_path} ({fmt} ground truth)" if known else str(rec.image_path),
                 "ground truth" if known else None, true_vps)


def image_frame(path: Path, pitch_deg=None, roll_deg=None, vfov_deg=None) -> Frame:
    """An image file, with its GT when pitch, roll and FoV are given (all three or none)."""
    given = [v is not None for v in (pitch_deg, roll_deg, vfov_deg)]
    if any(given) and not all(given):
        missing = [n for n, g in zip(("--pitch-deg", "--roll-deg", "--vfov-deg"), given) if not g]
        raise ValueError(f"ground truth needs all of pitch, roll and FoV: missing {', '.join(missing)}")
    image = read_rgb(path)
    h, w = image.shape[:2]
    if all(given):
        check_degrees(pitch_deg, roll_deg, vfov_deg)
        rec = record_from_camera(Path(path).name, camera.CameraGeometry.from_degrees(w, h, pitch_deg, roll_deg, vfov_deg), image=image)
        rec.image_path = Path(path)
        return Frame(rec, f"{path} (GT from the command line)", "ground truth")
    return Frame(ImageRecord(image_path=Path(path), name=Path(path).name, width=w, height=h, image=image), str(path))


def gt_frame(path: Path, gt_file: Path) -> Frame:
    """An image and its record in a ground-truth file (matched by file name)."""
    fmt, records = load_records(gt_file)
    name = Path(path).name
    matches = [r for r in records if r.image_path is not None and Path(r.image_path).name == name]
    if not matches:
        raise ValueError(f"{gt_file}: no record for {name}")
    rec = matches[0]
    rec.image_path = Path(path)
    return record_frame(rec, fmt)


def estimate(frame: Frame, calibrator, notes: list[str]) -> Frame:
    """Fill in the horizon, zenith and FoV from ``calibrator`` (the ``ctrlc calibrate`` route) and
    mark them NOT ground truth."""
    rec = frame.record
    cal = calibrator.calibrate(rec.image)
    rec.zenith_vp, rec.horizon, rec.vfov = cal.zenith_vp, cal.horizon, cal.vfov
    rec.pitch, rec.roll, rec.focal_px, rec.up = cal.pitch, cal.roll, cal.focal_px, cal.up
    rec.K_n = None
    how = cal.method + (f", {cal.checkpoint}" if cal.checkpoint else "")
    frame.truth = f"estimate by ctrlc calibrate ({how}), NOT ground truth"
    if notes:
        frame.truth += f"; {'; '.join(notes)}"
    return frame


# ---------------------------------------------------------------------------------------------
# Datasets
# ---------------------------------------------------------------------------------------------


def dataset_frames(spec: str, frames: int, start: int, size: tuple[int, int], seed: int) -> tuple[str, int, Iterator[Callable[[], Frame]]]:
    """``--dataset``: ``synthetic`` (rendered scenes, seeds start..), a ground-truth file or folder
    (York Urban ``gt.csv``, official lists, HLW, ECD), a folder of panoramas (``MANIFEST.tsv`` or
    2:1 images: one crop each, camera sampled from the GSV ranges) or a folder of plain images.
    -> (description, count, iterator of loaders). Raises ValueError for an unusable spec; the
    loaders raise ImageError for a bad image (the app skips it)."""
    if frames < 1:
        raise ValueError(f"--frames must be at least 1, got {frames}")
    if start < 0:
        raise ValueError(f"--start must be >= 0, got {start}")
    if spec == SYNTHETIC:
        seeds = range(start, start + frames)
        return f"synthetic scenes, seeds {seeds.start}..{seeds.stop - 1}", frames, (
            (lambda s=s: synthetic_frame(s, size)) for s in seeds)
    path = Path(spec)
    if not path.exists():
        raise ValueError(f"--dataset {spec}: not found (a GT file or folder, an image folder, or 'synthetic')")
    if path.is_dir() and _is_panorama_folder(path):
        return _panorama_frames(path, frames, start, size, seed)
    try:
        fmt, records = load_records(path)
    except DatasetFormatError as err:
        if not path.is_dir():
            raise ValueError(str(err)) from None
        fmt, records = "images", load_image_folder(path)
    records = records[start:start + frames]
    if not records:
        raise ValueError(f"--dataset {spec}: no images (after --start {start})")
    return f"{path} ({fmt}, {len(records)} images from {start})", len(records), (
        (lambda r=r: record_frame(r, fmt)) for r in records)


def _is_panorama_folder(path: Path) -> bool:
    if (path / "MANIFEST.tsv").exists():
        return True
    from ctrlc_core.imageio import image_size

    images = [p for p in sorted(path.iterdir()) if is_image_path(p)][:5]
    sizes = [image_size(p) for p in images]
    return bool(images) and all(s is not None and s[0] == 2 * s[1] for s in sizes)


def _panorama_frames(path: Path, frames: int, start: int, size: tuple[int, int], seed: int):
    from ctrlc_core.data.panorama import EquirectPanorama
    from ctrlc_core.data.splits import sample_camera

    panos = [p for p in sorted(path.iterdir()) if is_image_path(p)][start:start + frames]
    if not panos:
        raise ValueError(f"--dataset {path}: no panoramas (after --start {start})")

    def load(i: int, p: Path) -> Frame:
        pitch, roll, yaw, vfov = sample_camera(np.random.default_rng([seed, start + i]))
        pano = EquirectPanorama(read_rgb(p))
        return panorama_frame(p, size, *np.degrees([pitch, roll, vfov, yaw]), pano=pano)

    return f"{path} (panoramas, one crop each, {len(panos)} from {start})", len(panos), (
        (lambda i=i, p=p: load(i, p)) for i, p in enumerate(panos))


__all__ = ["Frame", "ImageError", "SYNTHETIC", "dataset_frames", "demo_frame", "estimate", "gt_frame", "image_frame",
           "panorama_frame", "parse_size", "record_frame", "synthetic_frame"]
