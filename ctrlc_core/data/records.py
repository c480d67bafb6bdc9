"""The one way from any source to an :class:`~ctrlc_core.data.formats.ImageRecord` with its pixels.

Sources: the embedded demo scene, a synthetic scene by seed, a crop of an equirectangular
panorama, an image file (with a camera when one is given), a record of a ground-truth file
(York Urban, official lists, HLW, ECD, matched by position or by file name) and whole datasets.
Training (``sources.py``), evaluation (``evaluate.py``), the camera viewer (``view_sources.py``)
and the label stepper and inspector (``apps/``) all take their records from here, so an image
and its ground truth mean the same thing everywhere.

A :class:`Frame` is a record as the apps show it: where it came from in words, and whether its
geometry is ground truth or an estimate (:func:`with_estimate`).

Errors are ``ValueError`` subclasses with one-line messages naming parameters, never flags:
``imageio.ImageError`` (images), :class:`PanoramaError`, ``formats.DatasetFormatError``.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .. import camera
from ..imageio import ImageError, image_size, is_image_path, read_rgb
from .formats import DatasetFormatError, ImageRecord, load_image_folder, load_records, load_york_urban
from .panorama import EquirectPanorama
from .splits import CameraRanges, sample_camera

SYNTHETIC = "synthetic"
PANORAMA_MANIFEST = "MANIFEST.tsv"


class PanoramaError(ValueError):
    """A panorama file that cannot be used; the message says why."""


# ---------------------------------------------------------------------------------------------
# Records from a camera, and a camera from a record
# ---------------------------------------------------------------------------------------------


def record_from_camera(name: str, geo: camera.CameraGeometry, image: np.ndarray | None = None, **meta) -> ImageRecord:
    """A record with exact ground truth from a ``CameraGeometry`` (synthetic or panorama crops)."""
    return ImageRecord(name=name, width=geo.width, height=geo.height, zenith_vp=geo.zenith_vp, horizon=geo.horizon,
                       vfov=geo.vfov, focal_px=geo.focal_px, pitch=geo.pitch, roll=geo.roll, up=geo.up, image=image,
                       meta=dict(meta))


def camera_of(rec: ImageRecord) -> camera.CameraGeometry | None:
    """The record's true camera with the principal point at the image centre (as CTRL-C models
    it and evaluation scores pitch, roll and FoV), or None without pitch, roll, FoV and size."""
    if None in (rec.width, rec.height, rec.pitch, rec.roll, rec.vfov):
        return None
    return camera.CameraGeometry(rec.width, rec.height, float(rec.pitch), float(rec.roll), float(rec.vfov))


def sized_record(rec: ImageRecord, image: np.ndarray | None = None) -> ImageRecord:
    """A loader's record, ready to score: its size must be known (``with_size``), which also fills
    in the true up vector. The principal point is the image centre unless ``K_n`` says otherwise."""
    if rec.width is None or rec.height is None:
        raise ValueError(f"{rec.image_path}: image size unknown (call with_size first)")
    rec.with_size(rec.width, rec.height)
    if image is not None:
        rec.image = image
    return rec


def loaded_record(rec: ImageRecord) -> ImageRecord:
    """A loader's record with its image read at full size and its size-dependent targets fresh
    (``ImageRecord.with_size``); raises ImageError for a bad image."""
    image = rec.load_image()
    rec.image = image
    rec.with_size(image.shape[1], image.shape[0])
    return rec


# ---------------------------------------------------------------------------------------------
# Rendered and cropped sources
# ---------------------------------------------------------------------------------------------


def demo_record() -> tuple[ImageRecord, str]:
    """The embedded demo scene (``demo_scene``) with exact GT and its true horizontal VPs ->
    (record, where it comes from in words)."""
    from .demo_scene import load_demo_scene

    scene = load_demo_scene()
    rec = record_from_camera("demo scene", scene.camera, image=scene.image)
    rec.horizontal_vps = scene.true_horizontal_vps
    return rec, scene.source


def synthetic_record(seed: int, size: tuple[int, int], ranges: CameraRanges | None = None,
                     name: str | None = None) -> ImageRecord:
    """Synthetic scene ``seed`` (``synthetic.render_scene``) at ``size`` (W, H) px with the camera
    the seed draws from ``ranges`` (default GSV): exact GT and true horizontal VPs."""
    from .synthetic import render_scene

    kwargs = {} if ranges is None else {"ranges": ranges}
    sc = render_scene(int(seed), size[0], size[1], **kwargs)
    rec = record_from_camera(name or f"synthetic:{seed}", sc.camera, image=sc.image)
    rec.horizontal_vps = np.asarray(sc.horizontal_vps)
    return rec


def list_panoramas(folder: str | Path) -> list[Path]:
    """Image files directly inside ``folder``, sorted by name."""
    return sorted(p for p in Path(folder).iterdir() if p.is_file() and is_image_path(p))


def is_panorama_folder(folder: str | Path) -> bool:
    """A folder of panoramas: it has a ``MANIFEST.tsv``, or its first five images are 2:1."""
    folder = Path(folder)
    if (folder / PANORAMA_MANIFEST).exists():
        return True
    images = list_panoramas(folder)[:5]
    sizes = [image_size(p) for p in images]
    return bool(images) and all(s is not None and s[0] == 2 * s[1] for s in sizes)


def read_panorama(path: str | Path, aspect_tolerance: float | None = None) -> np.ndarray:
    """A 2:1 equirectangular image file -> (Hp, Wp, 3) uint8 RGB at full size. 2:1 means within
    one pixel, or within ``aspect_tolerance`` (relative) when given. Raises PanoramaError (the
    reason, without the path)."""
    try:
        rgb = read_rgb(path, min_side=8)
    except ImageError as err:
        raise PanoramaError(str(err).removeprefix(f"{Path(path)}: ")) from err
    h, w = rgb.shape[:2]
    off = abs(w / h / 2.0 - 1.0) > aspect_tolerance if aspect_tolerance is not None else abs(w - 2 * h) > 1
    if off:
        raise PanoramaError(f"not an equirectangular panorama ({w}x{h} px, expected 2:1)")
    return rgb


def load_panorama(path: str | Path, aspect_tolerance: float | None = None) -> EquirectPanorama:
    """:func:`read_panorama`, ready to crop; the PanoramaError message starts with the path."""
    try:
        return EquirectPanorama(read_panorama(path, aspect_tolerance))
    except PanoramaError as err:
        raise PanoramaError(f"{path}: {err}") from None


def panorama_crop_record(pano: EquirectPanorama, size: tuple[int, int], vfov: float, pitch: float, roll: float,
                         yaw: float, name: str, **meta) -> ImageRecord:
    """The perspective crop of ``pano`` at ``size`` (W, H) px with the camera (radians) as a record
    with exact ground truth (``meta`` goes into ``rec.meta``)."""
    image, geo = pano.view(size[0], size[1], vfov, pitch, roll, yaw)
    return record_from_camera(name, geo, image=image, **meta)


# ---------------------------------------------------------------------------------------------
# Frames: records as the apps show them
# ---------------------------------------------------------------------------------------------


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


def demo_frame() -> Frame:
    rec, source = demo_record()
    return Frame(rec, f"embedded demo scene ({source})", "ground truth", rec.horizontal_vps)


def synthetic_frame(seed: int, size: tuple[int, int]) -> Frame:
    rec = synthetic_record(seed, size, name=f"synthetic {seed}")
    return Frame(rec, f"synthetic scene, seed {seed} (ctrlc_core.data.synthetic)", "ground truth", rec.horizontal_vps)


def panorama_frame(path: Path, size: tuple[int, int], pitch_deg: float, roll_deg: float, vfov_deg: float, yaw_deg: float,
                   pano: EquirectPanorama | None = None) -> Frame:
    """A perspective crop with exact ground truth (``pano``: the panorama already read)."""
    pano = pano or load_panorama(path, aspect_tolerance=0.05)
    rec = panorama_crop_record(pano, size, *np.radians([vfov_deg, pitch_deg, roll_deg, yaw_deg]), name=Path(path).name)
    return Frame(rec, f"panorama crop of {path}: pitch {pitch_deg:+.1f}°, roll {roll_deg:+.1f}°, vfov {vfov_deg:.1f}°, "
                      f"yaw {yaw_deg:+.1f}°", "ground truth")


def record_frame(rec: ImageRecord, fmt: str) -> Frame:
    """A loader's record with its image read (ImageError for a bad image)."""
    rec = loaded_record(rec)
    known = rec.zenith_vp is not None and rec.horizon is not None and rec.vfov is not None
    true_vps = rec.horizontal_vps if fmt == "yud" and rec.horizontal_vps is not None and len(rec.horizontal_vps) else None
    return Frame(rec, f"{rec.image_path} ({fmt} ground truth)" if known else str(rec.image_path),
                 "ground truth" if known else None, true_vps)


def image_frame(path: Path, pitch_deg: float | None = None, roll_deg: float | None = None,
                vfov_deg: float | None = None) -> Frame:
    """An image file, with its ground truth when pitch, roll and FoV (degrees) are all given."""
    image = read_rgb(path)
    h, w = image.shape[:2]
    if None not in (pitch_deg, roll_deg, vfov_deg):
        rec = record_from_camera(Path(path).name, camera.CameraGeometry.from_degrees(w, h, pitch_deg, roll_deg, vfov_deg), image=image)
        rec.image_path = Path(path)
        return Frame(rec, f"{path} (GT given with the image)", "ground truth")
    return Frame(ImageRecord(image_path=Path(path), name=Path(path).name, width=w, height=h, image=image), str(path))


def gt_frame(path: Path, gt_file: Path) -> Frame:
    """An image and its record in a ground-truth file (matched by file name)."""
    fmt, records = load_records(gt_file)
    name = Path(path).name
    matches = [r for r in records if r.image_path is not None and Path(r.image_path).name == name]
    if not matches:
        raise DatasetFormatError(f"{gt_file}: no record for {name}")
    rec = matches[0]
    rec.image_path = Path(path)
    return record_frame(rec, fmt)


def york_urban_record(gt_csv: str | Path, index: int) -> ImageRecord:
    """Record ``index`` (0-based position in the file) of a York Urban ``gt.csv`` (or database
    root), its image not yet read; raises DatasetFormatError naming the path given."""
    path = Path(gt_csv)
    if not path.exists():
        raise DatasetFormatError(f"{gt_csv}: not found")
    if path.is_file() and path.suffix.lower() != ".csv":
        raise DatasetFormatError(f"{gt_csv}: not a York Urban gt.csv (give the gt.csv file or the database's root folder)")
    try:
        records = load_york_urban(gt_csv)
    except OSError as err:
        raise DatasetFormatError(f"{gt_csv}: {err.strerror or err}") from err
    except (KeyError, ValueError) as err:
        raise DatasetFormatError(f"{gt_csv}: not a York Urban gt.csv ({err})") from err
    if not records:
        raise DatasetFormatError(f"{gt_csv}: no records")
    if not 0 <= index < len(records):
        raise DatasetFormatError(f"{gt_csv}: index {index} out of range (0..{len(records) - 1})")
    return records[index]


def with_estimate(frame: Frame, calibrator, notes: list[str]) -> Frame:
    """Fill in the horizon, zenith and FoV from ``calibrator`` (any route with ``calibrate``) and
    mark them NOT ground truth (``notes``: the route's one-line remarks, kept in the phrase)."""
    rec = frame.record
    cal = calibrator.calibrate(rec.image)
    rec.zenith_vp, rec.horizon, rec.vfov = cal.zenith_vp, cal.horizon, cal.vfov
    rec.pitch, rec.roll, rec.focal_px, rec.up = cal.pitch, cal.roll, cal.focal_px, cal.up
    rec.K_n = None
    how = cal.method + (f", {cal.checkpoint}" if cal.checkpoint else "")
    if cal.confidence is not None:
        how += f", confidence {cal.confidence:.2f}"
    if (cal.extras or {}).get("auto"):
        how += f": {cal.extras['auto']['why']}"
    frame.truth = f"estimate by ctrlc calibrate ({how}), NOT ground truth"
    if notes:
        frame.truth += f"; {'; '.join(notes)}"
    return frame


# ---------------------------------------------------------------------------------------------
# Datasets
# ---------------------------------------------------------------------------------------------


def dataset_frames(spec: str, frames: int, start: int, size: tuple[int, int], seed: int) -> tuple[str, int, Iterator[Callable[[], Frame]]]:
    """A dataset: ``synthetic`` (rendered scenes, seeds start..), a ground-truth file or folder
    (York Urban ``gt.csv``, official lists, HLW, ECD), a folder of panoramas (``MANIFEST.tsv`` or
    2:1 images: one crop each, camera sampled from the GSV ranges with ``[seed, start + i]``) or a
    folder of plain images; ``frames`` of them from position ``start``.
    -> (description, count, iterator of loaders). Raises ValueError for an unusable spec; the
    loaders raise ImageError for a bad image (the caller skips it)."""
    if frames < 1:
        raise ValueError(f"frames must be at least 1, got {frames}")
    if start < 0:
        raise ValueError(f"start must be >= 0, got {start}")
    if spec == SYNTHETIC:
        seeds = range(start, start + frames)
        return f"synthetic scenes, seeds {seeds.start}..{seeds.stop - 1}", frames, (
            (lambda s=s: synthetic_frame(s, size)) for s in seeds)
    path = Path(spec)
    if not path.exists():
        raise ValueError(f"{spec}: not found (a GT file or folder, an image folder, or 'synthetic')")
    if path.is_dir() and is_panorama_folder(path):
        return _panorama_frames(path, frames, start, size, seed)
    try:
        fmt, records = load_records(path)
    except DatasetFormatError as err:
        if not path.is_dir():
            raise ValueError(str(err)) from None
        fmt, records = "images", load_image_folder(path)
    records = records[start:start + frames]
    if not records:
        raise ValueError(f"{spec}: no images (after position {start})")
    return f"{path} ({fmt}, {len(records)} images from {start})", len(records), (
        (lambda r=r: record_frame(r, fmt)) for r in records)


def _panorama_frames(path: Path, frames: int, start: int, size: tuple[int, int], seed: int):
    panos = list_panoramas(path)[start:start + frames]
    if not panos:
        raise ValueError(f"{path}: no panoramas (after position {start})")

    def load(i: int, p: Path) -> Frame:
        pitch, roll, yaw, vfov = sample_camera(np.random.default_rng([seed, start + i]))
        try:
            pano = load_panorama(p, aspect_tolerance=0.05)
        except PanoramaError as err:
            raise ImageError(str(err)) from None  # the caller skips it, as a bad image
        return panorama_frame(p, size, *np.degrees([pitch, roll, vfov, yaw]), pano=pano)

    return f"{path} (panoramas, one crop each, {len(panos)} from {start})", len(panos), (
        (lambda i=i, p=p: load(i, p)) for i, p in enumerate(panos))


__all__ = ["Frame", "PanoramaError", "SYNTHETIC", "camera_of", "dataset_frames", "demo_frame", "demo_record", "gt_frame",
           "image_frame", "is_panorama_folder", "list_panoramas", "load_panorama", "loaded_record", "panorama_crop_record",
           "panorama_frame", "read_panorama", "record_frame", "record_from_camera", "sized_record", "synthetic_frame",
           "synthetic_record", "with_estimate", "york_urban_record"]
