"""Checks on image files before decoding: OpenCV decodes a truncated JPEG partially (the rest
grey) and reports it only on its C++ stderr, so truncation is detected from the file itself."""

from __future__ import annotations

import warnings
from pathlib import Path

JPEG_MAGIC = b"\xff\xd8"
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def pillow_loads(path: str | Path) -> bool:
    """Whether Pillow decodes the whole file without error."""
    try:
        from PIL import Image
    except ImportError:  # pragma: no cover - Pillow comes with torchvision
        return False
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            with Image.open(path) as im:
                im.load()
        return True
    except Exception:
        return False


def truncation_problem(path: str | Path, head: bytes | None = None, tail: bytes | None = None) -> str | None:
    """Why a JPEG or PNG file is incomplete, or None (also for other formats).

    A JPEG must end with its end-of-image marker and a PNG with its IEND chunk; files with
    trailing data after them (some cameras append some) are accepted when Pillow decodes them.
    ``head`` (first 16 bytes) and ``tail`` (last few KB) can be passed when already read.
    """
    path = Path(path)
    if head is None or tail is None:
        size = path.stat().st_size
        with open(path, "rb") as fh:
            head = fh.read(16)
            fh.seek(max(0, size - 4096))
            tail = fh.read()
    if head.startswith(JPEG_MAGIC):
        if not tail.rstrip(b"\x00\r\n\t ").endswith(b"\xff\xd9") and not pillow_loads(path):
            return "truncated or corrupt JPEG (no end-of-image marker)"
    elif head.startswith(PNG_MAGIC):
        if b"IEND" not in tail[-16:] and not pillow_loads(path):
            return "truncated or corrupt PNG (no IEND chunk)"
    return None
