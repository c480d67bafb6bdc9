"""Small ``log_*`` functions that turn core results into Rerun entities, and the drawing helpers
they need (colour maps, clamping far points into the view, circles on the Gaussian sphere).

Each function logs to the active recording (``rr.log``), at the time the caller set. Geometry
comes from ``ctrlc_core`` (``camera.vp_to_pixels``, ``camera.horizon_border_points_px``,
``lines.line_image_crossings_px``, ``camera.vp_directions``); entity paths from
:mod:`ctrlc_viz.rerun_paths`.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np
import pyarrow as pa
import rerun as rr
from rerun import encodings as rr_encodings

from ctrlc_core import camera
from ctrlc_core import lines as L

from . import colors
from . import rerun_paths as P

JPEG_QUALITY = 85
VIEW_MARGIN = 0.08  # the image view shows the image plus this fraction of its size on every side (far points sit in it)
LABEL_MARGIN_KEPT = 0.4  # labelled far points sit this far into the margin, their labels inside the view
SEGMENT_RADIUS = 1.5  # px
OUTLINE, OUTLINE_WIDTH = (20, 20, 20), 1.0  # the dark rim under segments (px beyond their radius)
HEAT_ALPHA = 190  # alpha of the hottest cell of a heat map (cold cells are transparent)
HEAT_COLORMAP = cv2.COLORMAP_INFERNO
DRAW_ORDER_HEAT = 5.0  # above the image (images default to -10 in 2D views), below lines
# Rerun draws an image with opacity 1.0 as opaque (its alpha channel ignored: the image below
# turns black); any opacity below 1 blends, per pixel alpha included (checked in the web viewer).
HEAT_OPACITY = 0.99
DRAW_ORDER_LINES = 20.0
DRAW_ORDER_POINTS = 30.0


# ---------------------------------------------------------------------------------------------
# Drawing helpers (colours, bounds, clamping, circles): no geometry of the camera here
# ---------------------------------------------------------------------------------------------


def rgb(c) -> np.ndarray:
    return np.asarray(c, np.uint8)


_LUTS: dict = {}


def colormap_lut(colormap: int = HEAT_COLORMAP) -> np.ndarray:
    """(256, 3) uint8 RGB table of an OpenCV colour map (built once: ``cv2.applyColorMap``
    rebuilds its table on every call)."""
    if colormap not in _LUTS:
        _LUTS[colormap] = np.ascontiguousarray(cv2.applyColorMap(np.arange(256, dtype=np.uint8).reshape(-1, 1), colormap)[:, 0, ::-1])
    return _LUTS[colormap]


def _to_u8(u: np.ndarray) -> np.ndarray:
    return (np.clip(np.nan_to_num(u, nan=0.0), 0.0, 1.0) * 255.0 + 0.5).astype(np.uint8)


def colormap_rgb(values: np.ndarray, vmin: float = 0.0, vmax: float = 1.0, colormap: int = HEAT_COLORMAP) -> np.ndarray:
    """(...,) values -> (..., 3) uint8 RGB through an OpenCV colour map over [vmin, vmax]."""
    values = np.asarray(values, np.float64)
    return colormap_lut(colormap)[_to_u8((values - vmin) / max(vmax - vmin, 1e-12))]


def heat_rgba(values: np.ndarray, alpha: int = HEAT_ALPHA, colormap: int = HEAT_COLORMAP) -> np.ndarray:
    """(..., h, w) values -> (..., h, w, 4) uint8 RGBA, each (h, w) map over its own range (min to
    max, so a nearly uniform map still shows where it peaks): colour map, and alpha rising with the
    value so that cold cells leave the image visible."""
    values = np.asarray(values, np.float32)  # attention weights are float32 already
    lo = values.min(axis=(-2, -1), keepdims=True)
    hi = values.max(axis=(-2, -1), keepdims=True)
    u8 = _to_u8((values - lo) / np.maximum(hi - lo, 1e-12))
    out = np.empty(values.shape + (4,), np.uint8)
    out[..., :3] = colormap_lut(colormap)[u8]
    out[..., 3] = (u8.astype(np.uint16) * alpha // 255).astype(np.uint8)
    return out


def view_bounds(width: float, height: float, margin: float = VIEW_MARGIN) -> tuple[float, float, float, float]:
    """(x0, y0, x1, y1) pixels: the image plus ``margin`` of its size on every side."""
    return (-margin * width, -margin * height, (1 + margin) * width, (1 + margin) * height)


def clamp_to_view(points_px: np.ndarray, directions_px: np.ndarray, width: float, height: float,
                  bounds: Sequence[float]) -> tuple[np.ndarray, np.ndarray]:
    """Where to draw points that may lie far outside the view: (M, 2) pixel points (NaN at
    infinity) and (M, 2) unit directions from the image centre towards them -> ((M, 2) drawn
    positions, (M,) bool clamped). Points inside ``bounds`` stay; the others move along the ray
    from the image centre to just inside the bounds."""
    p = np.asarray(points_px, np.float64).reshape(-1, 2)
    d = np.asarray(directions_px, np.float64).reshape(-1, 2)
    x0, y0, x1, y1 = bounds
    inside = np.all(np.isfinite(p), axis=1) & (p[:, 0] >= x0) & (p[:, 0] <= x1) & (p[:, 1] >= y0) & (p[:, 1] <= y1)
    centre = np.array([width / 2.0, height / 2.0])
    inset = 0.02 * min(x1 - x0, y1 - y0)
    lo, hi = np.array([x0 + inset, y0 + inset]), np.array([x1 - inset, y1 - inset])
    # the ray towards a finite point is the point's own direction from the centre
    towards = np.where(np.all(np.isfinite(p), axis=1, keepdims=True), p - centre, d)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.where(towards > 0, (hi - centre) / towards, np.where(towards < 0, (lo - centre) / towards, np.inf))
    t = np.min(t, axis=1, keepdims=True)
    t = np.where(np.isfinite(t), t, 0.0)
    return np.where(inside[:, None], p, centre + t * towards), ~inside


def labelled_bounds(bounds: Sequence[float], width: float, height: float, keep: float = LABEL_MARGIN_KEPT) -> tuple:
    """Where a labelled far point may sit: ``bounds`` drawn in towards the image, keeping ``keep``
    of the margin outside it, so that the label centred on the point is not cut at the view's edge."""
    x0, y0, x1, y1 = bounds
    return (-keep * -x0, -keep * -y0, width + keep * (x1 - width), height + keep * (y1 - height))


def vp_label(name: str, point_px: np.ndarray, direction_px: np.ndarray, clamped: bool) -> str:
    """The short on-image label: ``VP1``, ``VP1 (off view)`` or ``VP1 (at infinity)``; where it
    lies in pixels goes to the text panel (:func:`vp_position`), so labels stay short and apart."""
    if not np.all(np.isfinite(point_px)):
        return f"{name} (at infinity)"
    return name + (" (off view)" if clamped else "")


def vp_position(name: str, point_px: np.ndarray, direction_px: np.ndarray, clamped: bool) -> str:
    """``VP1 at (1234, -5678) px`` (with ``, off view: drawn on the border towards it`` when
    clamped) or ``VP1 at infinity, direction (dx, dy)``: the text panel's line for a far point."""
    if not np.all(np.isfinite(point_px)):
        return f"{name} at infinity, direction ({direction_px[0]:+.2f}, {direction_px[1]:+.2f})"
    return f"{name} at ({point_px[0]:.0f}, {point_px[1]:.0f}) px" + (", off view: drawn on the border towards it" if clamped else "")


def far_point_positions(points: np.ndarray, width: int, height: int, bounds: Sequence[float], names: Sequence[str]) -> list[str]:
    """:func:`vp_position` of (M, 3) homogeneous normalized points, clamped as :func:`log_far_points` draws them."""
    point_px, direction = camera.vp_to_pixels(np.asarray(points, np.float64).reshape(-1, 3), width, height)
    _, clamped = clamp_to_view(point_px, direction, width, height, labelled_bounds(bounds, width, height))
    return [vp_position(n, p, d, c) for n, p, d, c in zip(names, point_px, direction, clamped)]


def circle_3d(normal: np.ndarray, num: int = 181, radius: float = 1.0) -> np.ndarray:
    """(num, 3) points of the great circle perpendicular to ``normal`` (drawing only)."""
    n = np.asarray(normal, np.float64)
    n = n / max(np.linalg.norm(n), 1e-12)
    a = np.array([1.0, 0.0, 0.0]) if abs(n[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    e1 = np.cross(n, a)
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(n, e1)
    t = np.linspace(0.0, 2.0 * np.pi, num)
    return radius * (np.cos(t)[:, None] * e1 + np.sin(t)[:, None] * e2)


# ---------------------------------------------------------------------------------------------
# Logging
# ---------------------------------------------------------------------------------------------


def encode_jpeg(image_rgb: np.ndarray, quality: int = JPEG_QUALITY) -> bytes:
    """(H, W, 3) uint8 RGB -> JPEG bytes."""
    ok, buf = cv2.imencode(".jpg", cv2.cvtColor(np.ascontiguousarray(image_rgb, np.uint8), cv2.COLOR_RGB2BGR),
                           [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    if not ok:
        raise ValueError("JPEG encoding failed")
    return buf.tobytes()


_STATIC_SENT: set = set()


def log_static_once(path: str, *archetypes) -> None:
    """Log static data once per recording (it never changes: the annotation context, the sphere).
    An archetype may be given as a function that builds it, called only when it is sent."""
    key = (rr.get_recording_id(), path)
    if key not in _STATIC_SENT:
        rr.log(path, *[a() if callable(a) else a for a in archetypes], static=True)
        _STATIC_SENT.add(key)


def log_image(image_rgb: np.ndarray, path: str = P.IMAGE, quality: int = JPEG_QUALITY, static: bool = False) -> None:
    """The image, JPEG-compressed, with the line classes' AnnotationContext on the same entity."""
    rr.log(path, rr.EncodedImage(contents=encode_jpeg(image_rgb, quality), media_type="image/jpeg"), static=static)
    log_static_once(path, P.annotation_context())


def segment_strips(segments_px: np.ndarray) -> pa.Array:
    """(N, 4) pixel segments -> the Arrow array of their N two-point strips, converted once for
    several :func:`log_segments` of the same segments."""
    return rr.components.LineStrip2DBatch(np.asarray(segments_px, np.float32).reshape(-1, 2, 2)).pa_array


def log_segments(segments_px, path: str = P.SEGMENTS, class_ids=None, colors_rgb=None,
                 radius: float = SEGMENT_RADIUS, labels=None, outline: bool = True) -> None:
    """(N, 4) pixel segments (or their :func:`segment_strips`) as ONE batched LineStrips2D,
    coloured by class id (the annotation context) or by explicit (N, 3) colours (or later:
    :func:`send_segments_style`). ``outline``: a dark, wider copy underneath (``<path>_outline``),
    so that any colour reads on light façades and on dark roads alike."""
    strips = segments_px if isinstance(segments_px, pa.Array) else segment_strips(segments_px)
    if outline:
        log_outline(strips, f"{path}_outline", radius)
    rr.log(path, rr.LineStrips2D(strips, class_ids=class_ids, colors=colors_rgb, radii=radius, labels=labels,
                                 draw_order=DRAW_ORDER_LINES))


def log_outline(segments_px, path: str, radius: float = SEGMENT_RADIUS) -> None:
    """The dark rim of :func:`log_segments`: (N, 4) pixel segments (or their strips), wider by
    ``OUTLINE_WIDTH`` and drawn just below them."""
    strips = segments_px if isinstance(segments_px, pa.Array) else segment_strips(segments_px)
    rr.log(path, rr.LineStrips2D(strips, colors=[OUTLINE], radii=radius + OUTLINE_WIDTH, draw_order=DRAW_ORDER_LINES - 0.5))


def log_segment_colors(path: str, colors_rgb) -> None:
    """New colours for segments logged earlier at ``path`` (a partial update: the strips are
    not sent again)."""
    rr.log(path, rr.LineStrips2D.from_fields(colors=colors_rgb))


def log_line_chords(lines: np.ndarray, width: int, height: int, path: str = P.LINES, colors_rgb=None,
                    radius: float = 0.75) -> int:
    """(N, 3) normalized lines drawn across the image (one LineStrips2D); lines that miss the
    image are left out. Returns how many were drawn."""
    chords = L.line_image_crossings_px(lines, width, height)
    keep = np.all(np.isfinite(chords), axis=(1, 2))
    cols = colors_rgb
    if cols is not None and np.ndim(cols) == 2 and len(cols) == len(chords):
        cols = np.asarray(cols)[keep]  # one colour per line
    rr.log(path, rr.LineStrips2D(chords[keep].astype(np.float32), colors=cols, radii=radius, draw_order=DRAW_ORDER_LINES - 1))
    return int(keep.sum())


LABEL_DROP = 0.07  # of the image height: how far below its marker a dropped label sits (``label_below``)


def log_far_points(path: str, points: np.ndarray, width: int, height: int, bounds: Sequence[float], colors_rgb=None,
                   radii=3.0, names: Sequence[str] | None = None, show_labels: bool | None = None,
                   label_below: bool = False) -> np.ndarray:
    """(M, 3) homogeneous normalized points (VPs, candidates; may be far away or at infinity) as
    Points2D, clamped into the view; with ``names``, each gets a short label (``vp_label``; the
    positions for the text panel: :func:`far_point_positions`). ``label_below``: the labels go
    to ``path/labels``, ``LABEL_DROP`` of the image height below their markers, so that they do not
    cover the label of another marker at the same place (a pseudo VP on its true VP). Returns the
    (M,) clamped mask."""
    points = np.asarray(points, np.float64).reshape(-1, 3)
    point_px, direction = camera.vp_to_pixels(points, width, height)
    inside = bounds if names is None else labelled_bounds(bounds, width, height)
    pos, clamped = clamp_to_view(point_px, direction, width, height, inside)
    labels = None if names is None else [vp_label(n, p, d, c) for n, p, d, c in zip(names, point_px, direction, clamped)]
    if label_below and labels is not None:
        rr.log(path, rr.Points2D(pos.astype(np.float32), colors=colors_rgb, radii=radii, draw_order=DRAW_ORDER_POINTS))
        at = pos + np.array([0.0, LABEL_DROP * height])
        at[:, 1] = np.minimum(at[:, 1], inside[3])
        tone = colors_rgb
        if colors_rgb is not None and np.mean(np.asarray(colors_rgb, float)) > 200:  # white text on the light label box
            tone = [colors.LABEL_ON_LIGHT]  # is unreadable: dark text
        rr.log(f"{path}/labels", rr.Points2D(at.astype(np.float32), colors=tone, radii=0.5, labels=labels,
                                             show_labels=True if show_labels is None else show_labels,
                                             draw_order=DRAW_ORDER_POINTS))
        return clamped
    rr.log(path, rr.Points2D(pos.astype(np.float32), colors=colors_rgb, radii=radii, labels=labels, show_labels=show_labels,
                             draw_order=DRAW_ORDER_POINTS))
    return clamped


def log_horizon(path: str, horizon: np.ndarray, width: int, height: int, color=colors.HORIZON, label: str | None = None,
                radius: float = 2.0) -> None:
    """A horizon line (normalized) drawn between the image borders."""
    ends = camera.horizon_border_points_px(np.asarray(horizon, np.float64), width, height)
    rr.log(path, rr.LineStrips2D([ends.astype(np.float32)], colors=[color], radii=radius, labels=label,
                                 draw_order=DRAW_ORDER_LINES + 1))


def log_text(markdown: str, path: str = P.TEXT) -> None:
    rr.log(path, rr.TextDocument(markdown, media_type=rr.MediaType.MARKDOWN))


def log_scalar(name: str, value: float) -> None:
    """``metrics/<name>``; NaN (unknown) is not logged."""
    if np.isfinite(value):
        rr.log(P.metric_path(name), rr.Scalars(float(value)))


def clear(path: str) -> None:
    """Hide what an earlier stage logged at ``path`` (and below)."""
    rr.log(path, rr.Clear(recursive=True))


# -- the Gaussian sphere ----------------------------------------------------------------------


def log_sphere_frame(width: int, height: int, focal_px: float) -> None:
    """A wireframe unit sphere (static, once) and the camera's frustum (a Pinhole of this image;
    camera frame x right, y down, z forward)."""
    normals = [*np.eye(3), (1, 0, 1), (1, 0, -1), (0, 1, 1), (0, 1, -1)]
    log_static_once(P.SPHERE_GRID, lambda: rr.LineStrips3D(np.array([circle_3d(n) for n in normals], np.float32),
                                                           colors=[(70, 70, 70)], radii=0.003))
    rr.log(f"{P.SPHERE}/camera", rr.Pinhole(focal_length=float(focal_px), width=int(width), height=int(height),
                                           camera_xyz=rr.ViewCoordinates.RDF, image_plane_distance=0.5))


def log_sphere_points(path: str, points: np.ndarray, K_n: np.ndarray, colors_rgb=None, radii=0.02,
                      labels: Sequence[str] | None = None) -> None:
    """(M, 3) homogeneous normalized points (VPs, candidates) as their unit directions."""
    dirs = camera.vp_directions(np.asarray(points, np.float64).reshape(-1, 3), K_n)
    rr.log(path, rr.Points3D(dirs.astype(np.float32), colors=colors_rgb, radii=radii, labels=labels))


def log_sphere_horizon(up: np.ndarray, color=colors.HORIZON) -> None:
    """The horizon on the sphere: the great circle of directions perpendicular to ``up``."""
    rr.log(P.SPHERE_HORIZON, rr.LineStrips3D([circle_3d(up).astype(np.float32)], colors=[color], radii=0.006))


# -- heat maps over the feature grid ------------------------------------------------------------


def log_grid_transform(path: str, cell_size_px: tuple[float, float]) -> None:
    """Scale the (h, w) grid images below ``path`` so that cell (i, j) covers the pixels
    ``[j cw, (j + 1) cw) x [i ch, (i + 1) ch)`` of the image (the parent entity)."""
    cw, ch = cell_size_px
    rr.log(path, rr.Transform3D(scale=[float(cw), float(ch), 1.0]))


def log_heat_map(path: str, values: np.ndarray) -> None:
    """(h, w) values as an RGBA heat map image (one pixel per grid cell; see
    :func:`log_grid_transform` for its place on the image)."""
    rr.log(path, rr.Image(heat_rgba(values), draw_order=DRAW_ORDER_HEAT, opacity=HEAT_OPACITY))


def log_tensor(path: str, values: np.ndarray, dim_names: Sequence[str]) -> None:
    """A Tensor with its own value range (the colour map spans [min, max] of this tensor; attention
    weights are far below 1, so the viewer's default range would show them black)."""
    values = np.asarray(values, np.float32)
    rr.log(path, rr.Tensor(values, dim_names=list(dim_names), value_range=(float(values.min()), float(values.max()))))


# -- many time points in one call (rr.send_columns): one row per tick ---------------------------


@dataclass(frozen=True)
class Ticks:
    """The time points of a send: ``timeline`` = ``values``, plus a constant ``frame`` when set."""

    timeline: str
    values: tuple
    frame: int | None = None

    def __len__(self) -> int:
        return len(self.values)

    def columns(self, keep: np.ndarray | None = None) -> list:
        v = np.asarray(self.values, np.int64)
        v = v if keep is None else v[keep]
        cols = [rr.TimeColumn(self.timeline, sequence=v)]
        if self.frame is not None:
            cols.append(rr.TimeColumn(P.FRAME, sequence=np.full(len(v), self.frame, np.int64)))
        return cols


@dataclass(frozen=True)
class PreparedColumn:
    """A component column whose Arrow array is built once, to be sent at many entities: what
    ``rr.send_columns`` reads of a ``ComponentColumn`` (its descriptor and Arrow array), which
    rebuilds its list array on every read."""

    descriptor: object  # rr.ComponentDescriptor
    array: pa.Array

    @classmethod
    def of(cls, column) -> PreparedColumn:
        return cls(column.component_descriptor(), column.as_arrow_array())

    def component_descriptor(self):
        return self.descriptor

    def as_arrow_array(self) -> pa.Array:
        return self.array


def send_heat_maps(paths: Sequence[str], values: np.ndarray, ticks: Ticks) -> None:
    """(P, T, h, w) values -> at each of the P ``paths``, T RGBA heat maps over the ticks
    (:func:`heat_rgba`: each map scaled to its own range). One colour-mapping pass and one Arrow
    conversion for all; each path's buffer column is a slice of it."""
    rgba = heat_rgba(np.asarray(values))
    n, t, h, w = rgba.shape[:4]
    fmt = rr.components.ImageFormat(width=w, height=h, color_model="RGBA", channel_datatype="U8")
    shared = [PreparedColumn.of(c) for c in rr.Image.columns(
        format=[fmt] * t, draw_order=np.full(t, DRAW_ORDER_HEAT, np.float32), opacity=np.full(t, HEAT_OPACITY, np.float32))]
    (buffer,) = rr.Image.columns(buffer=_list_rows(rgba.reshape(n * t, -1), rr.components.ImageBufferBatch._ARROW_DATATYPE))
    buffers = buffer.component_batch.as_arrow_array()  # the n * t image buffers
    one_each = pa.array(np.arange(t + 1, dtype=np.int32))  # every row holds one buffer
    indexes = ticks.columns()
    for i, path in enumerate(paths):
        rows = pa.ListArray.from_arrays(one_each, buffers.slice(i * t, t))
        rr.send_columns(path, indexes=indexes, columns=[PreparedColumn(buffer.component_descriptor(), rows), *shared])


def send_segment_colors(path: str, colors_rgb: np.ndarray, ticks: Ticks) -> None:
    """(T, N, 3) colours of the N segments logged earlier at ``path``, one row per tick."""
    colors_rgb = np.asarray(colors_rgb, np.uint8)
    t, n = colors_rgb.shape[:2]
    cols = rr.LineStrips2D.columns(colors=colors_rgb.reshape(-1, colors_rgb.shape[-1])).partition([n] * t)
    rr.send_columns(path, indexes=ticks.columns(), columns=cols)


def _list_rows(values: np.ndarray, list_type: pa.DataType) -> pa.Array:
    """(T, n) values -> an Arrow list array of T rows of n items each, of ``list_type`` (what
    Rerun's converters build row by row, built in one pass)."""
    t, n = values.shape
    offsets = pa.array(np.arange(0, t * n + 1, n, dtype=np.int32))
    return pa.ListArray.from_arrays(offsets, pa.array(np.ascontiguousarray(values).reshape(-1)), type=list_type)


def tensor_rows(values: np.ndarray, dim_names: Sequence[str]) -> pa.Array:
    """(T, ...) float32 values -> the Arrow array of T ``TensorData`` rows with these dimension
    names: the rows Rerun's ``TensorData`` builds one at a time ("Tensors do not support
    batches"), built at once, so that a Tensor can go out over many time points in one send."""
    values = np.asarray(values, np.float32)
    dt = rr_encodings.TensorDataBatch._ARROW_DATATYPE
    t, dims = len(values), values.shape[1:]
    k = len(dims)
    if len(dim_names) != k:
        raise ValueError(f"{len(dim_names)} dimension names for tensors of shape {dims}")
    shape = _list_rows(np.tile(np.asarray(dims, np.uint64), (t, 1)), dt.field("shape").type)
    names = pa.ListArray.from_arrays(pa.array(np.arange(0, t * k + 1, k, dtype=np.int32)),
                                     pa.array(list(dim_names) * t, pa.utf8()), type=dt.field("names").type)
    union = dt.field("buffer").type  # a dense union over the element types; ours is F32
    j = [f.name for f in union].index("F32")
    children = [pa.nulls(0, type=f.type) for f in union]
    children[j] = _list_rows(values.reshape(t, -1), union[j].type)
    type_ids = pa.array(np.full(t, union.type_codes[j], np.int8))
    offsets = pa.array(np.arange(t, dtype=np.int32))
    buffer = pa.Array.from_buffers(type=union, length=t, buffers=[None, type_ids.buffers()[1], offsets.buffers()[1]], children=children)
    return pa.StructArray.from_arrays([shape, names, buffer], fields=list(dt))


def send_tensors(path: str, values: np.ndarray, dim_names: Sequence[str], ticks: Ticks) -> None:
    """(T, ...) values: one Tensor per tick, each with its own value range (as
    :func:`log_tensor`), in one send."""
    values = np.asarray(values, np.float32)
    rr.send_columns(path, indexes=ticks.columns(), columns=rr.Tensor.columns(
        data=tensor_rows(values, dim_names), value_range=[(float(v.min()), float(v.max())) for v in values]))


def send_scalars(name: str, values: Sequence[float], ticks: Ticks) -> None:
    """``metrics/<name>`` over the ticks; NaN (unknown) rows are left out."""
    values = np.asarray(values, np.float64)
    keep = np.isfinite(values)
    if keep.any():
        rr.send_columns(P.metric_path(name), indexes=ticks.columns(keep), columns=rr.Scalars.columns(scalars=values[keep]))


def send_texts(texts: Sequence[str], ticks: Ticks, path: str = P.TEXT) -> None:
    rr.send_columns(path, indexes=ticks.columns(), columns=rr.TextDocument.columns(
        text=list(texts), media_type=[rr.MediaType.MARKDOWN] * len(texts)))


def send_horizons(path: str, horizons: np.ndarray, width: int, height: int, ticks: Ticks, color=colors.HORIZON,
                  labels: Sequence[str] | None = None, radius: float = 2.0) -> None:
    """(T, 3) normalized horizons, one per tick, drawn between the image borders."""
    ends = camera.horizon_border_points_px(np.asarray(horizons, np.float64), width, height).astype(np.float32)  # (T, 2, 2)
    t = len(ends)
    rr.send_columns(path, indexes=ticks.columns(), columns=rr.LineStrips2D.columns(
        strips=ends, colors=[color] * t, radii=np.full(t, radius, np.float32), labels=labels,
        draw_order=np.full(t, DRAW_ORDER_LINES + 1, np.float32)))


def send_far_points(path: str, points: np.ndarray, width: int, height: int, bounds: Sequence[float], ticks: Ticks,
                    color, names: Sequence[str], radius: float = 7.0) -> None:
    """(T, 3) homogeneous points, one per tick, clamped into the view like :func:`log_far_points`."""
    point_px, direction = camera.vp_to_pixels(np.asarray(points, np.float64), width, height)
    pos, clamped = clamp_to_view(point_px, direction, width, height, labelled_bounds(bounds, width, height))
    t = len(pos)
    rr.send_columns(path, indexes=ticks.columns(), columns=rr.Points2D.columns(
        positions=pos.astype(np.float32), colors=[color] * t, radii=np.full(t, radius, np.float32),
        labels=[vp_label(n, p, d, c) for n, p, d, c in zip(names, point_px, direction, clamped)],
        show_labels=[True] * t, draw_order=np.full(t, DRAW_ORDER_POINTS, np.float32)))


def send_segments_style(path: str, colors_rgb: Sequence[np.ndarray], class_ids: Sequence[np.ndarray], ticks: Ticks) -> None:
    """Per tick: (N, 3) colours and (M,) class ids (M = 0 clears them) of segments logged earlier."""
    cols = np.concatenate([np.asarray(c, np.uint8) for c in colors_rgb])
    ids = np.concatenate([np.asarray(c, np.uint16) for c in class_ids])
    rr.send_columns(path, indexes=ticks.columns(), columns=[
        *rr.LineStrips2D.columns(colors=cols).partition([len(c) for c in colors_rgb]),
        *rr.LineStrips2D.columns(class_ids=ids).partition([len(c) for c in class_ids])])


def send_points_style(path: str, colors_rgb: Sequence[np.ndarray], radii: Sequence[np.ndarray], ticks: Ticks, archetype=rr.Points2D) -> None:
    """Per tick: (N, 3) colours and (N,) radii of points logged earlier at ``path``."""
    sizes = [len(c) for c in colors_rgb]
    cols = archetype.columns(colors=np.concatenate(colors_rgb), radii=np.concatenate(radii)).partition(sizes)
    rr.send_columns(path, indexes=ticks.columns(), columns=cols)
