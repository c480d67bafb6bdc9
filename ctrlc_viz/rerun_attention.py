"""The attention inspector's Rerun logging: one :class:`~ctrlc_core.calibrate.Inspection`, one
tick of the ``layer`` timeline per decoder layer.

Per layer:

- ``image/attention/<query>/mean`` and ``.../head_<k>``: the cross-attention of the zenith, FoV and
  horizon queries over the feature grid, as RGBA heat maps of one pixel per grid cell, placed on
  the image by a static scale (``FeatureGrid.cell_size_px``: the grid of the resized network input
  mapped back onto the ORIGINAL image, non-square and padded inputs included). Each map is scaled
  to its own range (min to max); the raw values are in ``attention/cross``, a Tensor (head, query, y, x).
- ``image/attention/lines/rank_<r>``: the cross-attention of the top-k line tokens (by the
  layer's max(vertical, horizontal) score, or the slots asked for), their segments in
  ``image/attention/lines/segments``.
- ``image/self_attention/<query>``: decoder self-attention from each query to the line tokens,
  as segment colours (summed over the slots that hold the same segment).
- ``image/scores/vertical`` / ``horizontal``: the layer's line scores as segment colours.
- ``image/horizon/pred``, ``image/zenith/pred``: the layer's predictions; ``.../gt`` when known;
  the layer's errors as scalars ``metrics/<error>``; a markdown text.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np
import rerun as rr

from ctrlc_core.evaluate import image_errors

from . import colors
from . import rerun_log as RL
from . import rerun_paths as P

DEFAULT_TOP_K = 3
ERROR_UNITS = {"horizon_error": "(of the image height)", "up_error_deg": "°", "zenith_error_deg": "°",
               "pitch_error_deg": "°", "roll_error_deg": "°", "fov_error_deg": "°"}


def visible_grid(grid) -> tuple[int, int]:
    """(rows, cols) of grid cells that start inside the image (cells over an aspect-keeping
    input's padding lie beyond it)."""
    (h, w), (cw, ch), (W, H) = grid.shape, grid.cell_size_px, grid.image_size
    return min(h, int(np.ceil(H / ch - 1e-9))), min(w, int(np.ceil(W / cw - 1e-9)))


def distinct_slots(ins) -> np.ndarray:
    """Positions of the first line slot of each distinct segment (slots repeat segments)."""
    idx = ins.slot_segment
    valid = np.flatnonzero(ins.prepared.mask & (idx >= 0))
    _, first = np.unique(idx[valid], return_index=True)
    return valid[np.sort(first)]


def per_segment(ins, slot_values: np.ndarray, slots: np.ndarray) -> np.ndarray:
    """(N,) values per line slot -> one value per distinct segment of ``slots`` (summed over the
    slots holding that segment)."""
    idx = ins.slot_segment
    ok = ins.prepared.mask & (idx >= 0)
    sums = np.bincount(idx[ok], weights=np.asarray(slot_values, np.float64)[ok], minlength=len(ins.prepared.segments_px))
    return sums[idx[slots]]


def top_line_slots(ins, layer: int, k: int, chosen: Sequence[int] | None = None) -> np.ndarray:
    """The line slots to show at ``layer``: ``chosen`` (slot indices), else the k distinct
    segments' slots with the highest max(vertical, horizontal) score."""
    if chosen:
        return np.asarray(chosen, np.int64)
    slots = distinct_slots(ins)
    score = np.maximum(ins.layers["vline"][layer, slots], ins.layers["hline"][layer, slots])
    return slots[np.argsort(-score, kind="stable")[:k]]


def _text(ins, layer: int, header: str, truth, errors: dict, slots: np.ndarray) -> str:
    cal = ins.layer_calibrations[layer]
    lines = [header, "", f"## Decoder layer {layer + 1}/{ins.num_layers}", "",
             f"- prediction: pitch {cal.pitch_deg:+.2f}°, roll {cal.roll_deg:+.2f}°, vfov {cal.vfov_deg:.1f}°"]
    if truth is not None and truth.pitch is not None:
        lines.append(f"- ground truth: pitch {np.degrees(truth.pitch):+.2f}°, roll {np.degrees(truth.roll):+.2f}°"
                     + (f", vfov {np.degrees(truth.vfov):.1f}°" if truth.vfov is not None else ""))
    finite = {k: v for k, v in errors.items() if np.isfinite(v)}
    if finite:
        lines.append("- errors: " + ", ".join(f"{k.replace('_deg', '')} {v:.3f}{ERROR_UNITS[k] if ERROR_UNITS[k] == '°' else ''}"
                                              for k, v in finite.items()))
    elif truth is None:
        lines.append("- no ground truth for this image (pass --gt FILE)")
    seg = ins.slot_segment
    lines.append("- line tokens shown (top-k by score): " + ", ".join(
        f"slot {s} (segment {seg[s]}: v {ins.layers['vline'][layer, s]:.2f}, h {ins.layers['hline'][layer, s]:.2f})" for s in slots))
    lines.append(f"- heat maps: each scaled to its own range (min to max); grid {ins.grid.shape[0]}x{ins.grid.shape[1]}, "
                 f"cell {ins.grid.cell_size_px[0]:.1f}x{ins.grid.cell_size_px[1]:.1f} px")
    return "\n".join(lines) + "\n"


def log_static_frame(ins, image: np.ndarray, truth=None, heads: int | None = None, top_k: int = DEFAULT_TOP_K) -> None:
    """What does not change over the layers (logged at the current time): the image, the grid
    transforms of every heat map, the segments of the line tokens (each layer then sends their
    colours only) and the ground truth."""
    RL.log_image(image)
    cell = ins.grid.cell_size_px
    heads = ins.attention["dec_cross"].shape[1] if heads is None else heads
    for q in ins.query_names:
        for head in [None] + list(range(heads)):
            RL.log_grid_transform(P.attention_path(q, head), cell)
    for r in range(top_k):
        RL.log_grid_transform(P.line_attention_path(r), cell)
    segs = ins.prepared.segments_px[ins.slot_segment[distinct_slots(ins)]]
    for path in [P.self_attention_path(q) for q in ins.query_names] + [P.score_path(k) for k in ("vertical", "horizontal")]:
        RL.log_segments(segs, path, colors_rgb=[colors.NEGATIVE], radius=2.0)
    w, h = ins.grid.image_size
    bounds = RL.view_bounds(w, h)
    if truth is not None and truth.horizon is not None:
        RL.log_horizon(P.horizon_path("gt"), truth.horizon, w, h, color=colors.TRUTH, label="GT horizon")
    if truth is not None and truth.zenith_vp is not None:
        RL.log_far_points(P.zenith_path("gt"), truth.zenith_vp, w, h, bounds, colors_rgb=[colors.TRUTH], radii=7.0,
                          names=["GT zenith"], show_labels=True)


def log_inspection(ins, image: np.ndarray, header: str = "", truth=None, tick: Callable[[int], int] = lambda layer: layer,
                   top_k: int = DEFAULT_TOP_K, chosen_slots: Sequence[int] | None = None, frame: int | None = None) -> list[dict]:
    """Every decoder layer of ``ins``: layer l goes to ``layer = tick(l)`` (and ``frame`` when
    given). ``image`` is the original image (RGB, the size the grid maps onto); ``truth`` an
    ImageRecord of its ground truth or None. Per-layer data goes out in one ``send_columns`` per
    entity. Returns the per-layer errors."""
    n_layers, nq = ins.num_layers, ins.num_queries
    ticks = RL.Ticks(P.LAYER, tuple(tick(layer) for layer in range(n_layers)), frame)
    rr.set_time(P.LAYER, sequence=ticks.values[0])
    if frame is not None:
        rr.set_time(P.FRAME, sequence=frame)
    shown = len(chosen_slots) if chosen_slots else top_k
    log_static_frame(ins, image, truth, top_k=shown)

    cross = ins.attention["dec_cross"]  # (L, heads, T, h, w)
    rows, cols = visible_grid(ins.grid)
    cross = cross[..., :rows, :cols]
    for qi, q in enumerate(ins.query_names):
        RL.send_heat_maps(P.attention_path(q), cross[:, :, qi].mean(1), ticks)
        for head in range(cross.shape[1]):
            RL.send_heat_maps(P.attention_path(q, head), cross[:, head, qi], ticks)
    slots = np.stack([top_line_slots(ins, layer, top_k, chosen_slots) for layer in range(n_layers)])  # (L, k)
    for r in range(slots.shape[1]):
        RL.send_heat_maps(P.line_attention_path(r), cross[np.arange(n_layers), :, nq + slots[:, r]].mean(1), ticks)

    distinct = distinct_slots(ins)
    self_att = ins.attention["dec_self"].mean(1)  # (L, T, T), target by source
    for qi, q in enumerate(ins.query_names):
        v = np.stack([per_segment(ins, self_att[layer, qi, nq:], distinct) for layer in range(n_layers)])
        RL.send_segment_colors(P.self_attention_path(q), np.stack([RL.colormap_rgb(x, 0.0, max(float(x.max()), 1e-12)) for x in v]), ticks)
    for kind, key in (("vertical", "vline"), ("horizontal", "hline")):
        RL.send_segment_colors(P.score_path(kind), RL.colormap_rgb(ins.layers[key][:, distinct]), ticks)

    w, h = ins.grid.image_size
    bounds = RL.view_bounds(w, h)
    seg_px = ins.prepared.segments_px
    errors = []
    for layer in range(n_layers):  # what has one small row per layer
        rr.set_time(P.LAYER, sequence=ticks.values[layer])
        RL.log_tensor(P.CROSS_TENSOR, ins.attention["dec_cross"][layer, :, :nq], ("head", "query", "y", "x"))
        RL.log_segments(seg_px[ins.slot_segment[slots[layer]]], f"{P.LINE_ATTENTION}/segments", colors_rgb=[colors.PREDICTION],
                        radius=3.0, labels=[f"rank {r + 1}: slot {s}" for r, s in enumerate(slots[layer])])
        cal = ins.layer_calibrations[layer]
        RL.log_horizon(P.horizon_path("pred"), cal.horizon, w, h, color=colors.PREDICTION, label=f"layer {layer + 1} horizon")
        RL.log_far_points(P.zenith_path("pred"), cal.zenith_vp, w, h, bounds, colors_rgb=[colors.PREDICTION], radii=7.0,
                          names=[f"layer {layer + 1} zenith"], show_labels=True)
        errors.append(image_errors(cal, truth) if truth is not None else {})
    for name in (errors[0] if errors else {}):
        RL.send_scalars(name, [e[name] for e in errors], ticks)
    RL.send_texts([_text(ins, layer, header, truth, errors[layer], slots[layer]) for layer in range(n_layers)], ticks)
    return errors
