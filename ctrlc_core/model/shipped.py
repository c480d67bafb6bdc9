"""Where the shipped demo checkpoint is (``weights/ctrlc-cpu-small-demo.pth``) and the note that
says it answered. Plain Python: the CLI's default route asks this before it knows whether a
network (and with it torch) is needed at all.
"""

from __future__ import annotations

import contextlib
import os
import re
from os import PathLike
from pathlib import Path

SHIPPED_CHECKPOINT_NAME = "ctrlc-cpu-small-demo.pth"
SHIPPED_ENV = "CTRLC_SHIPPED_WEIGHTS"
WEIGHTS_DIR = Path(__file__).resolve().parents[2] / "weights"
"""``weights/`` at the repository root, found relative to this package: the source tree and the
editable install (``pip install -e .``, what ``make`` does) import the package from the checkout.
A wheel / non-editable install does not carry ``weights/`` (25 MB); there
:func:`shipped_checkpoint` is None and ``--checkpoint PATH`` names the file."""


def shipped_checkpoint() -> Path | None:
    """The demo checkpoint that ships with the repository (``weights/ctrlc-cpu-small-demo.pth``),
    or None where the file is absent (a non-editable install, a checkout without it).
    ``$CTRLC_SHIPPED_WEIGHTS`` overrides: a path to use instead (e.g. for a wheel install), or
    ``none`` (or empty) for none at all (the classical fallback)."""
    env = os.environ.get(SHIPPED_ENV)
    if env is not None:
        if env.strip().lower() in ("", "none"):
            return None
        p = Path(env).expanduser()
    else:
        p = WEIGHTS_DIR / SHIPPED_CHECKPOINT_NAME
    return p if p.is_file() else None


def shipped_note(path: str | PathLike, alternatives: bool = True) -> str:
    """The one-line remark printed when the shipped weights are used because none were given;
    how the backbone started comes from the model card beside the file (``card.py``) when there is one.
    ``alternatives``: end with the other routes (other weights, the classical estimator); an app
    without a classical route asks for False."""
    import json

    init, panoramas = "", "real panoramas"
    with contextlib.suppress(OSError, ValueError, TypeError, AttributeError):
        notes = json.loads(Path(path).with_suffix(".json").read_text())["training"]["notes"]
        backbone = [n for n in notes if n.startswith("backbone")]
        if backbone:
            init = " from random init" if "random init" in backbone[0] else " from ImageNet backbone weights"
        counts = [m.group(1) for m in (re.search(r"(\d+) training \+ \d+ held-out panoramas", n) for n in notes) if m]
        if counts:  # the card's data note of its last run
            panoramas = f"crops of {counts[-1]} real panoramas"
    others = ": `checkpoint` for official weights, `method=classical` for the line-based estimator" if alternatives else \
        ": `checkpoint` for other weights"
    return (f"no `checkpoint`: using the shipped demo weights {Path(path).name} (a small cpu-small network trained on a "
            f"2-core CPU{init}, on synthetic scenes and {panoramas}; far from paper accuracy{others})")


__all__ = ["SHIPPED_CHECKPOINT_NAME", "SHIPPED_ENV", "WEIGHTS_DIR", "shipped_checkpoint", "shipped_note"]
