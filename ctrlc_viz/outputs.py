"""Output paths the user names (``--save``, ``--png``, ``--json``, ``--overlay``, ``--csv``, ...):
one policy for every app. A missing folder is created, and one line on stderr says so
(``created folder DIR for --save``); a folder that cannot be made is an OSError with one line.
"""

from __future__ import annotations

import sys
from pathlib import Path


def prepare_folder(folder: str | Path, flag: str | None = None, out=None) -> Path:
    """Create ``folder`` (and its parents) if missing. Where the user named it (``flag``) say so
    in one line on ``out`` (default stderr), naming the outermost folder that was missing; an
    app's own default path is created quietly (``flag=None``). Raises OSError (one line)."""
    folder = Path(folder)
    if folder.is_dir():
        return folder
    top = folder
    while not top.parent.exists() and top.parent != top:
        top = top.parent
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise OSError(f"cannot create folder {folder}{f' for {flag}' if flag else ''}: {err.strerror or err}") from None
    if flag:
        print(f"created folder {top} for {flag}", file=out or sys.stderr, flush=True)
    return folder


def prepare_output(path: str | Path, flag: str | None = None, out=None) -> Path:
    """:func:`prepare_folder` for the folder of the output FILE ``path``; returns ``path``."""
    path = Path(path)
    prepare_folder(path.parent, flag, out)
    return path


__all__ = ["prepare_folder", "prepare_output"]
