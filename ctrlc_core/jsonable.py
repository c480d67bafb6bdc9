"""JSON-ready values: numpy / torch scalars and arrays -> Python, non-finite floats -> None; JSON
Lines files read back (the training log)."""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from os import PathLike


def json_ready(x):
    """Recursively convert ``x`` for ``json.dumps(..., allow_nan=False)``: mappings (keys as
    strings), lists and tuples, numpy and torch arrays (``tolist``) and scalars (``item``), paths
    (``str``); NaN and infinities become None. Other values are returned as they are."""
    if isinstance(x, Mapping):
        return {str(k): json_ready(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [json_ready(v) for v in x]
    if isinstance(x, bool) or x is None or isinstance(x, str):
        return x
    if isinstance(x, int):
        return int(x)
    if isinstance(x, float):
        return x if math.isfinite(x) else None
    if isinstance(x, PathLike):
        return str(x)
    if hasattr(x, "tolist") and getattr(x, "ndim", 0) > 0:  # numpy / torch arrays
        return json_ready(x.tolist())
    if hasattr(x, "item"):  # numpy / torch scalars
        return json_ready(x.item())
    return x


def read_jsonl(path: str | PathLike) -> list[dict]:
    """The objects of a JSON Lines file, in order; blank lines are skipped, and so is a LAST line
    that does not parse (torn: a process killed mid-write). A bad line before the last one is
    damage, not a torn write: ValueError naming ``path:line``. Raises OSError."""
    with open(path, encoding="utf-8") as fh:
        lines = [(n, line) for n, line in enumerate(fh, 1) if line.strip()]
    rows = []
    for k, (n, line) in enumerate(lines):
        try:
            rows.append(json.loads(line))
        except json.JSONDecodeError as err:
            if k == len(lines) - 1:
                break
            raise ValueError(f"{path}:{n}: not a JSON object ({err.msg})") from None
    return rows
