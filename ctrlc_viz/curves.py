"""The cumulative horizon-error curve (the paper's Fig. 4) of one or several methods, as a PNG
(matplotlib's Figure without pyplot: no display, no global state). The curve and its AUC come from
``metrics.horizon_curve`` / ``metrics.horizon_auc``; this module only draws them."""

from __future__ import annotations

import textwrap
from os import PathLike

import numpy as np

from ctrlc_core import metrics as M


def save_horizon_curves(path: str | PathLike, errors: dict, max_error: float = 0.25, title: str | None = None) -> None:
    """Draw label -> (N,) horizon errors (fraction of the image height; non-finite ones left
    out) as cumulative curves on [0, max_error], each labelled with its AUC, into the PNG
    ``path``. Raises OSError when the file cannot be written, ValueError when no label has a
    finite error."""
    from matplotlib.figure import Figure  # no pyplot: no backend state, no display

    curves = {}
    for label, e in errors.items():
        e = np.asarray(e, dtype=np.float64).reshape(-1)
        e = e[np.isfinite(e)]
        if len(e):
            curves[label] = (M.horizon_curve(e, max_error), M.horizon_auc(e, max_error), len(e))
    if not curves:
        raise ValueError("no finite horizon error to draw")
    fig = Figure(figsize=(6.4, 4.8), dpi=100)
    ax = fig.add_subplot()
    styles = ("-", "--", ":", "-.")  # curves that coincide stay visible
    for i, (label, ((x, y), auc, n)) in enumerate(curves.items()):
        # the protocol's curve (its area is the AUC), with the drop to 0 before the smallest error;
        # the clipped errors (>= max_error) are not drawn as a riser at the right edge
        below = x < max_error
        y_end = y[below][-1] if below.any() else 0.0
        ax.plot(np.r_[0.0, x[0], x[below], max_error], np.r_[0.0, 0.0, y[below], y_end], linewidth=2,
                linestyle=styles[i % len(styles)], label=f"{label} (AUC {auc * 100:.2f}%, n={n})")
    ax.set_xlim(0.0, max_error)
    ax.set_ylim(0.0, 1.0)
    ax.set_xlabel("horizon error (fraction of the image height)")
    ax.set_ylabel("fraction of images")
    ax.set_title(textwrap.fill(title or "cumulative horizon error", 64), fontsize=10)
    ax.grid(True, alpha=0.3)
    ax.legend(loc="lower right", fontsize=8)
    fig.tight_layout()
    fig.savefig(str(path), format="png")
