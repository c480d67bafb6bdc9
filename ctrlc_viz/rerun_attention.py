"""The attention inspector's Rerun logging: one :class:`~ctrlc_core.calibrate.Inspection`, one
tick of the ``layer`` timeline per decoder layer.

Per layer:

- ``image/attention/<query>/mean`` and ``.../head_<k>``: the cross-attention of the zenith, FoV and
  horizon queries over the feature grid, as RGBA heat maps of one pixel per grid cell, placed on
  the image by the scale on ``image/attention`` (``FeatureGrid.cell_size_px``: the grid of the resized network input
  mapped back onto the ORIGINAL image, non-square and padded inputs included). Each map is scaled
  to its own range (min to max); the raw values are in ``attention/cross``, a Tensor (head, query, y, x).
- ``image/attention/lines/rank_<r>``: the cross-attention of the top-k line tokens (by the
  layer's max(vertical, horizontal) score, or the slots asked for), their segments in
  ``image/line_tokens``.
- ``image/self_attention/<query>``: decoder self-attention from each query to the line tokens,
  as segment colours (summed over the slots that hold the same segment).
- ``image/scores/vertical`` / ``horizontal``: the layer's line scores as segment colours.
- ``image/token_outline``: the dark rim under those segments, logged once and shown in each of
  those views; ``image/colour_scale``: the inferno bar under the image, its ends labelled.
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
TOKEN_RADIUS = 2.0  # px: the line tokens' segments in the self-attention and score views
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


TOP_CELLS = 3  # the strongest grid cells of each query's map, listed with their weights in the text panel


def cell_lines(query_names: Sequence[str], maps: np.ndarray, cell_size_px: tuple[float, float], top: int = TOP_CELLS) -> list[str]:
    """Per query, its head-mean cross-attention map (Q, h, w) in numbers: the colour scale's ends
    (each map spans its own min..max) and the ``top`` strongest cells with their pixel boxes."""
    cw, ch = cell_size_px
    out = []
    for name, m in zip(query_names, maps):
        flat = np.argsort(m, axis=None)[::-1][:top]
        cells = []
        for r, c in zip(*np.unravel_index(flat, m.shape)):
            cells.append(f"({r}, {c}) {m[r, c]:.4f} [x {c * cw:.0f}–{(c + 1) * cw:.0f}, y {r * ch:.0f}–{(r + 1) * ch:.0f} px]")
        out.append(f"- {name}: scale {m.min():.4f} (black) to {m.max():.4f} (yellow); strongest cells (row, col): " + ", ".join(cells))
    return out


def legend_line() -> str:
    """The inspector's one legend (its plots show none): what each colour means, in every view."""
    series = ", ".join(f"{label} {name}" for label, _, name in colors.ERROR_SERIES.values())
    return ("- colours: cyan this layer's prediction, white the ground truth, lime the line tokens shown; attention and line "
            "scores on the inferno bar under the image (black low, purple, orange, yellow high); error plots: " + series)


def _text(ins, layer: int, header: str, truth, errors: dict, slots: np.ndarray, query_maps: np.ndarray | None = None,
          where: str = "", details: str = "") -> str:
    """The layer's text panel: ``header`` (the image's title), the layer's section (legend first),
    then ``details`` (the checkpoint and the input)."""
    cal = ins.layer_calibrations[layer]
    last = ins.num_layers - 1
    lines = [header, "", f"## Decoder layer {layer} of 0–{last}" + (" (the output)" if layer == last else "") + where, "",
             legend_line(),
             f"- prediction: pitch {cal.pitch_deg:+.2f}°, roll {cal.roll_deg:+.2f}°, vfov {cal.vfov_deg:.1f}°; "
             + RL.far_point_positions(cal.zenith_vp, cal.width, cal.height, RL.view_bounds(cal.width, cal.height),
                                      [f"layer {layer} zenith"])[0]]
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
    shown = ", ".join(f"slot {s} (segment {seg[s]}: v {ins.layers['vline'][layer, s]:.2f}, h {ins.layers['hline'][layer, s]:.2f})"
                      for s in slots)
    lines.append("- line tokens shown (top-k by score): " + (shown or "none: no line segment was found, the answer comes "
                                                             "from the image alone (status no_lines)"))
    lines.append(f"- heat maps: each scaled to its own range (min to max); grid {ins.grid.shape[0]}x{ins.grid.shape[1]}, "
                 f"cell {ins.grid.cell_size_px[0]:.1f}x{ins.grid.cell_size_px[1]:.1f} px")
    if query_maps is not None:
        lines += ["", "### Cross-attention weights (head mean)", ""] + cell_lines(ins.query_names, query_maps, ins.grid.cell_size_px)
    if details:
        lines += ["", "### Input", "", details]
    return "\n".join(lines) + "\n"


COLOUR_BAR = (0.08, 1.008, 0.3, 0.028)  # x, y, width, height as fractions of the image: the bar under its left part
COLOUR_BAR_LABEL_GAP = 0.05  # of the image width: "low" and "high" centred this far beyond the bar's ends


def log_colour_bar(width: int, height: int) -> None:
    """The inferno scale as a bar under the image (``image/colour_scale``), "low" and "high" beside
    its ends (not over them), in every view with heat maps or scores; logged once per image, at
    its first layer (the size may differ between images)."""
    x, y, w, h = COLOUR_BAR
    ramp = np.tile(np.linspace(0.0, 1.0, 64, dtype=np.float32), (2, 1))  # two rows: Rerun would squeeze one away
    bar = np.empty((2, 64, 4), np.uint8)
    bar[..., :3], bar[..., 3] = RL.colormap_rgb(ramp), 255
    rr.log(P.COLOUR_SCALE, rr.Transform3D(translation=[x * width, y * height, 0.0], scale=[w * width / 64, h * height / 2, 1.0]),
           rr.Image(bar, draw_order=RL.DRAW_ORDER_HEAT))
    g = COLOUR_BAR_LABEL_GAP  # the labels hang below their points, from the bar's top, beside it
    ends = np.array([[(x - g) * width, (y - 0.004) * height], [(x + w + g) * width, (y - 0.004) * height]], np.float32)
    rr.log(P.COLOUR_SCALE_LABELS, rr.Points2D(ends, radii=0.5, colors=[colors.LABEL_ON_LIGHT], labels=["low", "high"], show_labels=True,
                                             draw_order=RL.DRAW_ORDER_POINTS))


def log_static_frame(ins, image: np.ndarray, truth=None) -> None:
    """What does not change over the layers (logged at the current time): the image, the grid
    transform above every heat map, the segments of the line tokens (each layer then sends their
    colours only) and their shared rim, the colour bar, the error series' colours (once per
    recording) and the ground truth."""
    if image is not None:
        RL.log_image(image)
    RL.log_grid_transform(P.ATTENTION, ins.grid.cell_size_px)
    segs = RL.segment_strips(ins.prepared.segments_px[ins.slot_segment[distinct_slots(ins)]])
    for path in [P.self_attention_path(q) for q in ins.query_names] + [P.score_path(k) for k in ("vertical", "horizontal")]:
        RL.log_segments(segs, path, colors_rgb=[colors.NEGATIVE], radius=TOKEN_RADIUS, outline=False)
    RL.log_outline(segs, P.TOKEN_OUTLINE, TOKEN_RADIUS)  # one rim for the five views
    w, h = ins.grid.image_size
    bounds = RL.view_bounds(w, h)
    log_colour_bar(w, h)
    for name, (label, rgb, _) in colors.ERROR_SERIES.items():
        RL.log_static_once(P.metric_path(name), lambda label=label, rgb=rgb: rr.SeriesLines(colors=[rgb], names=[label]))
    if truth is not None and truth.horizon is not None:  # unlabelled: the legend names the colours
        RL.log_horizon(P.horizon_path("gt"), truth.horizon, w, h, color=colors.GT_MARKER)
    if truth is not None and truth.zenith_vp is not None:
        RL.log_far_points(P.zenith_path("gt"), truth.zenith_vp, w, h, bounds, colors_rgb=[colors.GT_MARKER], radii=7.0,
                          names=["GT zenith"], show_labels=True)


def log_inspection(ins, image: np.ndarray, header: str = "", truth=None, tick: Callable[[int], int] = lambda layer: layer,
                   top_k: int = DEFAULT_TOP_K, chosen_slots: Sequence[int] | None = None, frame: int | None = None,
                   details: str = "") -> list[dict]:
    """Every decoder layer of ``ins``: layer l goes to ``layer = tick(l)`` (and ``frame`` when
    given). ``image`` is the original image (RGB, the size the grid maps onto; None when the
    caller logged it already); ``header`` tops every text panel, ``details`` (the checkpoint, the
    input) ends it; ``truth`` an
    ImageRecord of its ground truth or None. Per-layer data goes out in one ``send_columns`` per
    entity. Returns the per-layer errors."""
    n_layers, nq = ins.num_layers, ins.num_queries
    ticks = RL.Ticks(P.LAYER, tuple(tick(layer) for layer in range(n_layers)), frame)
    rr.set_time(P.LAYER, sequence=ticks.values[0])
    if frame is not None:
        rr.set_time(P.FRAME, sequence=frame)
    log_static_frame(ins, image, truth)

    cross = ins.attention["dec_cross"]  # (L, heads, T, h, w)
    rows, cols = visible_grid(ins.grid)
    cross = cross[..., :rows, :cols]
    heads = cross.shape[1]
    slots = np.stack([top_line_slots(ins, layer, top_k, chosen_slots) for layer in range(n_layers)])  # (L, k)
    queries = np.moveaxis(cross[:, :, :nq], 2, 0)  # (Q, L, heads, h, w)
    lines = cross[np.arange(n_layers)[:, None], :, nq + slots].mean(2)  # (L, k, h, w): head mean of each shown token
    paths = [P.attention_path(q, head) for q in ins.query_names for head in [None] + list(range(heads))]
    paths += [P.line_attention_path(r) for r in range(slots.shape[1])]
    maps = np.concatenate([np.concatenate([queries.mean(2, keepdims=True), queries], axis=2).transpose(0, 2, 1, 3, 4).reshape(-1, n_layers, rows, cols),
                           lines.transpose(1, 0, 2, 3)])  # (paths, L, h, w) in the order of ``paths``
    RL.send_heat_maps(paths, maps, ticks)

    distinct = distinct_slots(ins)
    self_att = ins.attention["dec_self"][:, :, :nq].mean(1)  # (L, queries, T): the query rows, target by source
    for qi, q in enumerate(ins.query_names):
        v = np.stack([per_segment(ins, self_att[layer, qi, nq:], distinct) for layer in range(n_layers)])
        RL.send_segment_colors(P.self_attention_path(q), np.stack([RL.colormap_rgb(x, 0.0, max(float(x.max(initial=0.0)), 1e-12)) for x in v]), ticks)
    for kind, key in (("vertical", "vline"), ("horizontal", "hline")):
        RL.send_segment_colors(P.score_path(kind), RL.colormap_rgb(ins.layers[key][:, distinct]), ticks)

    w, h = ins.grid.image_size
    seg_px = ins.prepared.segments_px
    k = slots.shape[1]
    rr.send_columns(P.LINE_TOKENS, indexes=ticks.columns(), columns=rr.LineStrips2D.columns(
        strips=seg_px[ins.slot_segment[slots.ravel()]].reshape(-1, 2, 2).astype(np.float32),
        labels=[f"rank {r + 1}: slot {s}" for row in slots for r, s in enumerate(row)],
        colors=[colors.LINE_TOKEN] * slots.size, radii=np.full(slots.size, 3.0, np.float32)).partition([k] * n_layers))
    cals = ins.layer_calibrations
    RL.send_horizons(P.horizon_path("pred"), np.array([c.horizon for c in cals]), w, h, ticks, color=colors.LAYER_PREDICTION)
    RL.send_far_points(P.zenith_path("pred"), np.array([c.zenith_vp for c in cals]), w, h, RL.view_bounds(w, h), ticks,
                       color=colors.LAYER_PREDICTION, names=[f"layer {layer} zenith" for layer in range(n_layers)])
    RL.send_tensors(P.CROSS_TENSOR, ins.attention["dec_cross"][:, :, :nq], ("head", "query", "y", "x"), ticks)
    errors = [{k: v for k, v in image_errors(c, truth, line_labels=False).items() if k in ERROR_UNITS} if truth is not None else {}
              for c in cals]
    for name in (errors[0] if errors else {}):
        RL.send_scalars(name, [e[name] for e in errors], ticks)
    query_maps = queries.mean(2)  # (Q, L, h, w): what the head-mean views show
    where = ["" if frame is None else f" (image {frame}: timeline {P.LAYER} #{t})" for t in ticks.values]
    RL.send_texts([_text(ins, layer, header, truth, errors[layer], slots[layer], query_maps[:, layer], where[layer], details)
                   for layer in range(n_layers)], ticks)
    return errors
