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
    damage: ValueError naming ``path:line``, unless it is a torn write continued by the next
    record on the same line (older resumed logs), whose record is kept. Raises OSError."""
    with open(path, encoding="utf-8") as fh:
        lines = [(n, line) for n, line in enumerate(fh, 1) if line.strip()]
    rows = []
    for k, (n, line) in enumerate(lines):
        try:
            rows.append(json.loads(line))
        except json.JSONDecodeError as err:
            if k == len(lines) - 1:
                break
            joined = _after_torn_write(line)
            if joined is None:
                raise ValueError(f"{path}:{n}: not a JSON object ({err.msg})") from None
            rows.append(joined)
    return rows


def _after_torn_write(line: str):
    """A torn write that the next write continued on the same line (logs resumed before their
    writers cut torn tails): the whole object at the end of the line, or None."""
    start = line.rfind('{"kind"')
    while start > 0:
        try:
            return json.loads(line[start:])
        except json.JSONDecodeError:
            start = line.rfind('{"kind"', 0, start)
    return None
