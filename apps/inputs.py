"""The apps' input flags, checked and handed to ``ctrlc_core.data.records`` (which turns every
source into an ImageRecord with its pixels): sizes, degrees, the ground-truth flags of an image,
a panorama crop's camera, ``--dataset``. Messages name the flags; the work is in ``records``.
"""

from __future__ import annotations

from pathlib import Path

from ctrlc_core.data import records as R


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


def image_frame(path: Path, pitch_deg=None, roll_deg=None, vfov_deg=None) -> R.Frame:
    """IMAGE with --pitch-deg / --roll-deg / --vfov-deg (all three or none)."""
    given = [v is not None for v in (pitch_deg, roll_deg, vfov_deg)]
    if any(given) and not all(given):
        missing = [n for n, g in zip(("--pitch-deg", "--roll-deg", "--vfov-deg"), given) if not g]
        raise ValueError(f"ground truth needs all of pitch, roll and FoV: missing {', '.join(missing)}")
    if all(given):
        check_degrees(pitch_deg, roll_deg, vfov_deg)
    frame = R.image_frame(path, pitch_deg, roll_deg, vfov_deg)
    if frame.is_truth:
        frame.source = f"{path} (GT from the command line)"
    return frame


def panorama_frame(path: Path, size: tuple[int, int], pitch_deg: float, roll_deg: float, vfov_deg: float,
                   yaw_deg: float) -> R.Frame:
    """--panorama with its crop's camera."""
    check_degrees(pitch_deg, roll_deg, vfov_deg)
    return R.panorama_frame(path, size, pitch_deg, roll_deg, vfov_deg, yaw_deg)


def dataset_frames(spec: str, frames: int, start: int, size: tuple[int, int], seed: int):
    """--dataset SPEC with --frames and --start -> ``records.dataset_frames``."""
    if frames < 1:
        raise ValueError(f"--frames must be at least 1, got {frames}")
    if start < 0:
        raise ValueError(f"--start must be >= 0, got {start}")
    try:
        return R.dataset_frames(spec, frames, start, size, seed)
    except ValueError as err:
        raise type(err)(f"--dataset {err}") from None


__all__ = ["check_degrees", "dataset_frames", "image_frame", "panorama_frame", "parse_size"]
