"""A tiny painter's-algorithm rasterizer for the synthetic scenes: project 3-D polygons with a
pinhole camera, clip them, fill them with OpenCV, and find which 3-D edges stay visible.

Coordinates: world points are (..., 3) metres; ``q = K R (X - C)`` are homogeneous pixel
coordinates whose third entry is the depth along the optical axis. Pixels follow OpenCV (pixel
centres at integer coordinates, x right, y down) with the principal point at (W/2, H/2), as in
``camera.py`` and the official code. Polygons are drawn with 4 fractional bits (``shift=4``).

Besides the RGB image the canvas keeps an (H, W) uint16 *id buffer*: every surface that can hide
something (a facade, a pole, a tree crown) is also filled there with its own id; 0 is the sky and
1 the ground. ``visible_edges`` uses it to keep only the parts of 3-D edges that are seen.
"""

from __future__ import annotations

import cv2
import numpy as np

SHIFT = 4  # fractional bits of the polygon vertices given to OpenCV
_ONE = float(1 << SHIFT)
SKY_ID, GROUND_ID = 0, 1


def clip_polygon(poly: np.ndarray, normal: np.ndarray, offset: float) -> np.ndarray:
    """Sutherland-Hodgman: keep the part of a convex or simple polygon (V, D) where
    ``poly @ normal + offset >= 0``. Returns (V', D), possibly empty."""
    d = poly @ normal + offset
    inside = d >= 0.0
    if inside.all():
        return poly
    if not inside.any():
        return poly[:0]
    out = []
    n = len(poly)
    for i in range(n):
        j = (i + 1) % n
        if inside[i]:
            out.append(poly[i])
        if inside[i] != inside[j]:
            t = d[i] / (d[i] - d[j])
            out.append(poly[i] + t * (poly[j] - poly[i]))
    return np.array(out)


class Canvas:
    """RGB image plus id buffer of one camera. ``K`` (3, 3) pixel intrinsics, ``R`` (3, 3)
    world->camera rotation, ``center`` (3,) camera centre in the world, ``near`` (m) near plane."""

    def __init__(self, width: int, height: int, K: np.ndarray, R: np.ndarray, center: np.ndarray, near: float = 0.05):
        self.width, self.height = int(width), int(height)
        self.P = K @ R  # q = P (X - C)
        self.center = np.asarray(center, dtype=np.float64)
        self.near = float(near)
        self.focal_px = float(K[0, 0])
        self.image = np.zeros((self.height, self.width, 3), np.uint8)
        self.ids = np.zeros((self.height, self.width), np.uint16)
        # guard band: 2-D clipping keeps coordinates below 2^15 px, which OpenCV's fixed point holds
        g = float(max(64, min(4 * max(self.width, self.height), 32000 - max(self.width, self.height))))
        self._guard = [(np.array([1.0, 0.0]), g), (np.array([-1.0, 0.0]), self.width + g),
                       (np.array([0.0, 1.0]), g), (np.array([0.0, -1.0]), self.height + g)]
        self._guard_lo = np.array([-g, -g])
        self._guard_hi = np.array([self.width + g, self.height + g])

    def to_q(self, points: np.ndarray) -> np.ndarray:
        """(..., 3) world points -> (..., 3) homogeneous pixel coordinates (q_z = depth)."""
        return (points - self.center) @ self.P.T

    def polygons(self, world: np.ndarray) -> tuple[list[np.ndarray], np.ndarray]:
        """(N, V, 3) world polygons -> (list of (V', 2) int32 fixed-point pixel polygons, (K,)
        index of the input each came from, increasing). Polygons are clipped at the near plane
        and a guard band; those entirely behind the camera or off-screen are dropped."""
        q = self.to_q(np.asarray(world, dtype=np.float64))
        z = q[..., 2]
        front = z >= self.near
        all_in = front.all(axis=1)
        pieces: list[tuple[int, np.ndarray]] = []
        out: list[np.ndarray] = []
        src = np.zeros(0, dtype=np.int64)
        if all_in.any():
            idx = np.flatnonzero(all_in)
            p = q[idx, :, :2] / z[idx, :, None]
            lo, hi = p.min(axis=1), p.max(axis=1)
            on = (hi[:, 0] >= 0) & (lo[:, 0] <= self.width) & (hi[:, 1] >= 0) & (lo[:, 1] <= self.height)
            safe = on & (lo >= self._guard_lo).all(axis=1) & (hi <= self._guard_hi).all(axis=1)
            out = list(np.rint(p[safe] * _ONE).astype(np.int32))
            src = idx[safe]
            for k in np.flatnonzero(on & ~safe):
                pieces.extend((idx[k], poly) for poly in self._guard_clip(p[k]))
        for k in np.flatnonzero(front.any(axis=1) & ~all_in):
            poly = clip_polygon(q[k], np.array([0.0, 0.0, 1.0]), -self.near)
            if len(poly) >= 3:
                pieces.extend((k, pp) for pp in self._guard_clip(poly[:, :2] / poly[:, 2:3]))
        if pieces:
            out = out + [pp for _, pp in pieces]
            src = np.concatenate([src, np.array([k for k, _ in pieces], dtype=np.int64)])
            order = np.argsort(src, kind="stable")
            out, src = [out[i] for i in order], src[order]
        return out, src

    def _guard_clip(self, poly2d: np.ndarray) -> list[np.ndarray]:
        for normal, offset in self._guard:
            poly2d = clip_polygon(poly2d, normal, offset)
            if len(poly2d) < 3:
                return []
        return [np.rint(poly2d * _ONE).astype(np.int32)]

    def present_ids(self, n: int) -> np.ndarray:
        """(n,) bool: which ids 0..n-1 appear anywhere in the id buffer."""
        hist = cv2.calcHist([self.ids], [0], None, [n], [0, n])  # unit-wide integer bins
        return hist.ravel() > 0

    def fill(self, polys: list[np.ndarray], color=None, face_id: int | None = None) -> None:
        """Fill fixed-point polygons (from ``polygons``): with ``color`` in the image
        (anti-aliased), with ``face_id`` in the id buffer."""
        if not polys:
            return
        if color is not None:
            cv2.fillPoly(self.image, polys, color, cv2.LINE_AA, SHIFT)
        if face_id is not None:
            cv2.fillPoly(self.ids, polys, int(face_id), cv2.LINE_8, SHIFT)

    def disc(self, center_world: np.ndarray, radius_m: float, color=None, face_id: int | None = None) -> None:
        """A camera-facing disc (tree crowns, lamps): a projected circle, like ``fill``."""
        q = self.to_q(np.asarray(center_world, dtype=np.float64))
        if q[2] < self.near:
            return
        c = q[:2] / q[2]
        r = self.focal_px * radius_m / q[2]
        big = 4 * max(self.width, self.height)
        if r < 0.5 or r > big or c[0] < -r or c[1] < -r or c[0] > self.width + r or c[1] > self.height + r:
            return
        ci = (int(round(c[0] * _ONE)), int(round(c[1] * _ONE)))
        ri = int(round(r * _ONE))
        if color is not None:
            cv2.circle(self.image, ci, ri, color, -1, cv2.LINE_AA, SHIFT)
        if face_id is not None:
            cv2.circle(self.ids, ci, ri, int(face_id), -1, cv2.LINE_8, SHIFT)


def _seen_at(canvas: Canvas, x, y, own, feature_px, min_feature_px, padded) -> np.ndarray:
    """(S,) bool: a sample's owner is in the id buffer at its pixel or a 4-neighbour, and its
    feature is at least ``min_feature_px`` wide. ``padded``: the id buffer with a 1-px border."""
    w = canvas.width + 2
    flat = (np.rint(y).astype(np.int64) + 1) * w + np.rint(x).astype(np.int64) + 1
    v = padded[flat]
    seen = (v == own[:, 0]) | (v == own[:, 1])
    rest = np.flatnonzero(~seen)
    for off in (-w, -1, 1, w):  # the neighbours only where the pixel itself fails
        v = padded[flat[rest] + off]
        hit = (v == own[rest, 0]) | (v == own[rest, 1])
        seen[rest[hit]] = True
        rest = rest[~hit]
    return seen & (feature_px >= min_feature_px)


def visible_edges(
    canvas: Canvas,
    p0: np.ndarray,
    p1: np.ndarray,
    owners: np.ndarray,
    scale_m: np.ndarray,
    min_length_px: float = 10.0,
    min_feature_px: float = 2.0,
    step_px: float = 1.0,
    coarse: int = 4,
    present: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Visible parts of 3-D segments, in pixels.

    p0, p1 (M, 3) world endpoints; owners (M, 2) ids of the surfaces the edge lies on (-1: none);
    scale_m (M,) the size (m) of the feature the edge bounds (a window's width, a stripe's width).

    Each segment is clipped at the near plane and to the image ``[0, W-1] x [0, H-1]``, then
    sampled every ``coarse * step_px``, and every ``step_px`` between two coarse samples that
    disagree. A sample counts as seen when one of its owners appears in the id buffer at its
    pixel or one of the 4 neighbours (so edges on a silhouette pass) and its feature projects at
    least ``min_feature_px`` wide (thinner features do not make a resolvable edge). Each run of
    seen samples at least ``min_length_px`` long becomes one output segment. The occlusion test is
    therefore exact up to about a pixel at the ends of runs; an occluder narrower than the coarse
    step that hides a stretch between two seen samples can be missed.

    ``present`` may pass ``canvas.present_ids(n)`` when the caller already has it (n above every
    owner id). Returns ``(segments (K, 4) float64 [x0, y0, x1, y1], source (K,) index into the
    inputs)``.
    """
    empty = (np.zeros((0, 4)), np.zeros(0, dtype=np.int64))
    owners = np.asarray(owners, dtype=np.int64).reshape(-1, 2)
    scale_m = np.asarray(scale_m, dtype=np.float64).reshape(-1)
    # surfaces that appear nowhere in the id buffer hide all their edges
    if present is None or len(present) <= owners.max(initial=0):
        present = canvas.present_ids(int(owners.max(initial=0)) + 2)
    shown = present[np.maximum(owners, 0)] & (owners >= 0)
    keep = shown.any(axis=1)
    p0, p1, owners, scale_m = np.asarray(p0, np.float64)[keep], np.asarray(p1, np.float64)[keep], owners[keep], scale_m[keep]
    index = np.flatnonzero(keep)
    if len(p0) == 0:
        return empty
    q0, q1 = canvas.to_q(p0), canvas.to_q(p1)
    z0, z1 = q0[:, 2], q1[:, 2]
    near = canvas.near
    keep = (z0 >= near) | (z1 >= near)
    q0, q1, z0, z1 = q0[keep], q1[keep], z0[keep], z1[keep]
    src = np.flatnonzero(keep)
    # near-plane clipping in q (linear in the world point, so exact)
    with np.errstate(divide="ignore", invalid="ignore"):
        t_near = (near - z0) / (z1 - z0)  # finite wherever one end is in front and one behind
    dq = q1 - q0
    q0, q1 = (q0 + np.where(z0 < near, t_near, 0.0)[:, None] * dq,
              q0 + np.where(z1 < near, t_near, 1.0)[:, None] * dq)
    a, b = q0[:, :2] / q0[:, 2:3], q1[:, :2] / q1[:, 2:3]
    w0, w1 = 1.0 / q0[:, 2], 1.0 / q1[:, 2]  # inverse depth is affine along the projected line
    # Liang-Barsky clipping to the image
    d = b - a
    t_lo, t_hi = np.zeros(len(a)), np.ones(len(a))
    ok = np.ones(len(a), dtype=bool)
    xmax, ymax = canvas.width - 1.0, canvas.height - 1.0
    for pk, qk in ((-d[:, 0], a[:, 0]), (d[:, 0], xmax - a[:, 0]), (-d[:, 1], a[:, 1]), (d[:, 1], ymax - a[:, 1])):
        par = pk == 0
        ok &= ~(par & (qk < 0))
        with np.errstate(divide="ignore", invalid="ignore"):
            r = np.where(par, 0.0, qk / np.where(par, 1.0, pk))
        t_lo = np.where(~par & (pk < 0), np.maximum(t_lo, r), t_lo)
        t_hi = np.where(~par & (pk > 0), np.minimum(t_hi, r), t_hi)
    ok &= t_lo < t_hi
    a, d, w0, w1, src = a[ok], d[ok], w0[ok], w1[ok], src[ok]
    t_lo, t_hi = t_lo[ok], t_hi[ok]
    length = np.linalg.norm(d, axis=1) * (t_hi - t_lo)
    # long enough, and the feature is wide enough somewhere (inverse depth is monotone along it)
    w_max = np.maximum(w0 + t_lo * (w1 - w0), w0 + t_hi * (w1 - w0))
    big = (length >= min_length_px) & (canvas.focal_px * scale_m[src] * w_max >= min_feature_px)
    a, d, w0, w1, src, t_lo, t_hi, length = a[big], d[big], w0[big], w1[big], src[big], t_lo[big], t_hi[big], length[big]
    if len(a) == 0:
        return empty
    # coarse samples along each clipped segment (one gather of the per-edge values)
    n = np.ceil(length / (coarse * step_px)).astype(np.int64) + 1
    edge = np.repeat(np.arange(len(a)), n)
    k = np.arange(edge.size) - (np.cumsum(n) - n)[edge]
    per = np.column_stack([a, d, t_lo, (t_hi - t_lo) / np.maximum(n - 1, 1), w0, w1 - w0, canvas.focal_px * scale_m[src]])
    own_e = owners[src]
    padded = np.pad(canvas.ids, 1, mode="edge").ravel()

    def probe(edge, t):
        pe = per[edge]
        x, y = pe[:, 0] + t * pe[:, 2], pe[:, 1] + t * pe[:, 3]
        feature_px = pe[:, 8] * (pe[:, 6] + t * pe[:, 7])  # feature size over depth, in pixels
        return x, y, _seen_at(canvas, x, y, own_e[edge], feature_px, min_feature_px, padded)

    t = per[edge, 4] + per[edge, 5] * k
    x, y, seen = probe(edge, t)
    # fine samples between coarse neighbours of one edge that disagree, spliced in after the first
    flip = np.flatnonzero((seen[:-1] != seen[1:]) & (edge[:-1] == edge[1:]))
    if len(flip) and coarse > 1:
        j = np.arange(1, coarse) / coarse
        f_edge = np.repeat(edge[flip], coarse - 1)
        f_t = (t[flip, None] + j * (t[flip + 1] - t[flip])[:, None]).ravel()
        fx, fy, f_seen = probe(f_edge, f_t)
        extra = np.zeros(len(edge), np.int64)
        extra[flip] = coarse - 1
        pos = np.arange(len(edge)) + np.concatenate([[0], np.cumsum(extra)[:-1]])
        f_pos = (pos[flip, None] + np.arange(1, coarse)).ravel()
        total = len(edge) + len(f_edge)
        merged = []
        for coarse_v, fine_v in ((edge, f_edge), (x, fx), (y, fy), (seen, f_seen)):
            out = np.empty(total, dtype=coarse_v.dtype)
            out[pos], out[f_pos] = coarse_v, fine_v
            merged.append(out)
        edge, x, y, seen = merged
    # runs of seen samples, never across two edges
    same_prev = np.concatenate([[False], edge[1:] == edge[:-1]])
    same_next = np.concatenate([edge[:-1] == edge[1:], [False]])
    prev = np.concatenate([[False], seen[:-1]]) & same_prev
    nxt = np.concatenate([seen[1:], [False]]) & same_next
    starts = np.flatnonzero(seen & ~prev)
    ends = np.flatnonzero(seen & ~nxt)
    e = edge[starts]
    segs = np.column_stack([x[starts], y[starts], x[ends], y[ends]])
    segs = np.clip(segs, 0.0, [xmax, ymax, xmax, ymax])  # rounding can step 1e-13 px outside
    pa, pb = segs[:, :2], segs[:, 2:]
    long_ = np.linalg.norm(pb - pa, axis=1) >= min_length_px
    return segs[long_], index[src[e[long_]]]
