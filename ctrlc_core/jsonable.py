"""JSON-ready values: numpy / torch scalars and arrays -> Python, non-finite floats -> None."""

from __future__ import annotations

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
