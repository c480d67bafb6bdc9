"""Procedural Manhattan-world street scenes with exact ground truth (camera, VPs, edges).

``render_scene(seed, ...)`` lays out a city grid (roads along the world x and z axes, sidewalks,
road markings, box buildings with windows, ledges and doors), optionally adds clutter that breaks
the Manhattan assumption (rotated buildings, poles, signs, trees; clouds and noise for texture),
and renders it with a painter's algorithm (``raster.py``): sky and ground first, then every
object from far to near, each face filled with ``cv2.fillPoly``.

World frame (``camera.py``): x right, y DOWN along gravity, z forward at zero yaw; the ground is
the plane y = 0 and the camera stands at y = -camera_height. The camera is
``R = camera.rotation_world_to_camera(pitch, roll, yaw)`` with the principal point at (W/2, H/2),
so the ground truth is exactly ``CameraGeometry(width, height, pitch, roll, vfov)``.

Ground-truth edges: every straight 3-D edge drawn (box corners and rooflines, window and door
borders, ledges, curbs, markings, poles, sign borders) is projected, clipped at the near plane and
to the image, and kept only where it is seen: samples along it must find one of its own surfaces
in the renderer's id buffer within one pixel, and the feature it bounds must project at least
2 px wide (see ``raster.visible_edges``). Each edge carries the index of the VP its 3-D direction
points to: 0 vertical (zenith), 1 world x axis, 2 world z axis, -1 none (clutter).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from .. import camera
from .raster import GROUND_ID, Canvas, clip_polygon, visible_edges
from .splits import GSV_RANGES, CameraRanges, sample_camera

VERTICAL, AXIS_X, AXIS_Z, NO_VP = 0, 1, 2, -1
UP = np.array([0.0, -1.0, 0.0])  # world up (y points down)
_BAND, _FRAME, _GLASS, _SHOP, _DOOR = 0, 1, 2, 5, 6  # facade rectangle groups (glass: 2, 3, 4), in drawing order
EX, EZ = np.array([1.0, 0.0, 0.0]), np.array([0.0, 0.0, 1.0])


@dataclass(frozen=True)
class SyntheticScene:
    """One rendered scene and its exact ground truth.

    image (H, W, 3) uint8 RGB; K (3, 3) pixel intrinsics; R (3, 3) world->camera rotation;
    pitch, roll, yaw, vfov in radians; focal_px; zenith_vp (3,) and horizon (3,) normalized
    homogeneous, unit (``camera.py``); horizontal_vps (2, 3) the true VPs of the world x and z
    axes, unit ``K_n R e_x`` and ``K_n R e_z``; edges_px (M, 4) visible straight edges
    [x0, y0, x1, y1] in pixels; edge_vp_index (M,) int8 in {0, 1, 2, -1} (module docstring);
    position (3,) the camera centre in world metres: a world point X is ``R (X - position)`` in
    the camera frame.
    """

    image: np.ndarray
    K: np.ndarray
    R: np.ndarray
    pitch: float
    roll: float
    yaw: float
    vfov: float
    focal_px: float
    zenith_vp: np.ndarray
    horizon: np.ndarray
    horizontal_vps: np.ndarray
    edges_px: np.ndarray
    edge_vp_index: np.ndarray
    seed: int
    position: np.ndarray | None = None

    @property
    def height(self) -> int:
        return self.image.shape[0]

    @property
    def width(self) -> int:
        return self.image.shape[1]

    @property
    def camera(self) -> camera.CameraGeometry:
        return camera.CameraGeometry(self.width, self.height, self.pitch, self.roll, self.vfov)

    @property
    def vps(self) -> np.ndarray:
        """(3, 3) zenith, x-axis and z-axis VPs, rows indexed like ``edge_vp_index``."""
        return np.vstack([self.zenith_vp, self.horizontal_vps])


# ---------------------------------------------------------------------------------------------
# Colours (RGB)
# ---------------------------------------------------------------------------------------------

_FACADES = np.array([[150, 82, 62], [196, 176, 146], [160, 158, 152], [218, 212, 200], [122, 92, 72],
                     [112, 126, 140], [208, 178, 112], [176, 120, 96], [96, 98, 104], [190, 196, 186]], float)
_NOISE_TILE: dict[str, np.ndarray] = {}


def _noise_tile() -> np.ndarray:
    """A fixed (1024, 1024, 3) uint8 Gaussian noise field (mean 128, sd 32), built once and
    doubled so any 512x512 window at any offset below 512 is a plain slice."""
    if "t" not in _NOISE_TILE:
        base = np.random.default_rng(20210313).normal(128.0, 32.0, (512, 512, 3))
        base = np.clip(base, 0, 255).astype(np.uint8)
        _NOISE_TILE["t"] = np.tile(base, (2, 2, 1))
    return _NOISE_TILE["t"]


def _luma(c) -> float:
    return float(np.asarray(c, float) @ np.array([0.299, 0.587, 0.114]))


def _contrast(c, ref: float, min_diff: float = 45.0) -> np.ndarray:
    """Colour c, darkened or brightened so its luma differs from ``ref`` by at least min_diff."""
    c = np.asarray(c, float)
    y = _luma(c)
    if abs(y - ref) >= min_diff:
        return c
    up, down = ref + min_diff, ref - min_diff
    target = up if (y >= ref and up <= 250.0) or down < 5.0 else down
    return np.clip(c * (target / y) if y > 1.0 else c + target, 0, 255)


def _color(c) -> tuple:
    return tuple(float(v) for v in np.clip(c, 0, 255))


# ---------------------------------------------------------------------------------------------
# Edge collection
# ---------------------------------------------------------------------------------------------


class _Edges:
    """3-D segments with their owners (surface ids), VP index and feature size (m)."""

    def __init__(self):
        self.parts: list[tuple] = []

    def add(self, p0, p1, vp, owner0, owner1=-1, scale=1.0):
        """p0, p1 (N, 3); the other arguments are scalars or (N,) arrays."""
        p0 = np.asarray(p0, float).reshape(-1, 3)
        n = len(p0)
        full = lambda v, dt: np.full(n, v, dt) if np.ndim(v) == 0 else np.asarray(v, dt)  # noqa: E731
        self.parts.append((p0, np.asarray(p1, float).reshape(-1, 3), full(vp, np.int8),
                           np.stack([full(owner0, np.int64), full(owner1, np.int64)], axis=1), full(scale, float)))

    def add_rects(self, corners, label_a, label_b, owner, size_a, size_b):
        """Edges of N rectangles (N, 4, 3) with corners c0..c3: c0->c1 and c3->c2 run along
        direction A (VP label ``label_a``, the feature across them is ``size_b`` m), c1->c2 and
        c0->c3 along B (``label_b``, ``size_a``). Labels, owner and sizes: scalars or (N,)."""
        c = np.asarray(corners, float)
        n = len(c)
        rep = lambda v: np.tile(np.broadcast_to(v, (n,)), 2)  # noqa: E731
        self.add(np.concatenate([c[:, 0], c[:, 3], c[:, 1], c[:, 0]]), np.concatenate([c[:, 1], c[:, 2], c[:, 2], c[:, 3]]),
                 np.concatenate([rep(label_a), rep(label_b)]), np.tile(np.broadcast_to(owner, (n,)), 4),
                 scale=np.concatenate([rep(size_b), rep(size_a)]))

    def arrays(self):
        if not self.parts:
            z = np.zeros((0, 3))
            return z, z, np.zeros(0, np.int8), np.zeros((0, 2), np.int64), np.zeros(0)
        return tuple(np.concatenate(x) for x in zip(*self.parts))


class _Batch:
    """Things drawn in order with a single projection: groups of (N, 4, 3) quads and discs, each
    with a colour (image) and/or an id (id buffer)."""

    def __init__(self):
        self.entries: list[tuple] = []  # (quads or None, disc or None, colour, id)

    def add(self, quads, color=None, face_id=None):
        if len(quads):
            self.entries.append((np.asarray(quads, float), None, None if color is None else _color(color), face_id))

    def add_disc(self, center, radius_m, color=None, face_id=None):
        self.entries.append((None, (center, radius_m), None if color is None else _color(color), face_id))

    def draw(self, cv: Canvas) -> None:
        groups = [e[0] for e in self.entries if e[0] is not None]
        if not groups:
            polys, bounds = [], np.zeros(1, np.int64)
        else:
            polys, src = cv.polygons(np.concatenate(groups))
            bounds = np.searchsorted(src, np.concatenate([[0], np.cumsum([len(g) for g in groups])]))
        g = 0
        for quads, disc, color, face_id in self.entries:
            if quads is None:
                cv.disc(disc[0], disc[1], color, face_id)
                continue
            if bounds[g + 1] > bounds[g]:
                cv.fill(polys[bounds[g]:bounds[g + 1]], color, face_id)
            g += 1


@dataclass
class _Item:
    """One object of the painter's algorithm: occluders (quads (N, 4, 3) with ids (N,), discs
    (centre, radius, id)) for the id pass, and ``draw(batch)`` for the colour pass and edges."""

    dist: float
    quads: np.ndarray
    ids: np.ndarray
    discs: list
    draw: object


# ---------------------------------------------------------------------------------------------
# Scene
# ---------------------------------------------------------------------------------------------


class _Builder:
    """Lays out and draws one scene. All lengths in metres."""

    def __init__(self, rng: np.random.Generator, canvas: Canvas, clutter: bool, extent_m: float,
                 anchor: np.ndarray | None = None):
        self.rng, self.cv, self.c, self.clutter, self.extent = rng, canvas, canvas.center, clutter, extent_m
        # what the city holds (blocks, markings, street furniture) is chosen around the anchor, so
        # cameras at other positions with the same anchor see the same scene
        self.anchor = canvas.center if anchor is None else np.asarray(anchor, dtype=np.float64)
        self.anchored = anchor is not None
        self.edges = _Edges()
        self.next_id = GROUND_ID + 1
        self.items: list[_Item] = []
        self.present: np.ndarray | None = None  # ids left in the id buffer after the id pass
        sun_az, sun_el = rng.uniform(-np.pi, np.pi), rng.uniform(np.radians(25), np.radians(65))
        self.sun = np.array([np.cos(sun_el) * np.sin(sun_az), -np.sin(sun_el), np.cos(sun_el) * np.cos(sun_az)])
        self.ambient = rng.uniform(0.5, 0.68)
        self.haze_m = rng.uniform(250.0, 700.0)
        self.sky_zenith = np.array([62, 112, 196]) * rng.uniform(0.85, 1.1)
        self.sky_horizon = np.array([182, 204, 226]) * rng.uniform(0.9, 1.05)
        self.asphalt = np.array([72, 72, 76]) * rng.uniform(0.8, 1.2)
        self.style_seed = int(rng.integers(2**62))  # each building's looks: its own stream, whatever the view
        self.walk_color = np.array([156, 152, 144]) * rng.uniform(0.85, 1.1)

    def new_ids(self, n: int) -> list[int]:
        self.next_id += n
        return list(range(self.next_id - n, self.next_id))

    def haze(self, color, dist):
        a = 1.0 - np.exp(-np.asarray(dist, float) / self.haze_m)
        return (1.0 - a)[..., None] * np.asarray(color, float) + a[..., None] * self.sky_horizon

    # --- background -------------------------------------------------------------------------

    def background(self, K: np.ndarray, R: np.ndarray, cam_height: float) -> None:
        """Sky (gradient and clouds) and hazy ground from each pixel's elevation, at 1/8 size."""
        cv, rng = self.cv, self.rng
        w, h = max(2, cv.width // 8), max(2, cv.height // 8)
        xs = ((np.arange(w) + 0.5) * (cv.width / w) - 0.5).astype(np.float32)
        ys = ((np.arange(h) + 0.5) * (cv.height / h) - 0.5).astype(np.float32)
        # horizon in pixels l = K^-T up: l.p / |K^-1 p| is the sine of the pixel's elevation
        l = (np.linalg.inv(K).T @ (R @ UP)).astype(np.float32)
        f, cx, cy = K[0, 0], K[0, 2], K[1, 2]
        num = l[0] * xs[None, :] + (l[1] * ys + l[2])[:, None]
        den = np.sqrt((((xs - cx) / f) ** 2)[None, :] + (((ys - cy) / f) ** 2 + 1.0)[:, None])
        sin_el = num / den
        sky_t = np.clip(sin_el, 0.0, 1.0) ** 0.6
        clouds = cv2.resize(rng.uniform(0, 1, (6, 10)).astype(np.float32), (w, h), interpolation=cv2.INTER_CUBIC)  # soft blobs
        cloud_a = np.clip((clouds - 0.6) * 2.0, 0, 0.6) * np.clip(sin_el * 6, 0, 1)
        if self.anchored:  # clouds drawn in image space would move with the camera
            cloud_a = np.zeros_like(cloud_a)
        haze_a = np.exp(-cam_height / (self.haze_m * np.maximum(-sin_el, np.float32(1e-6))))  # 1 - haze
        mottle = cv2.resize(rng.uniform(0.93, 1.07, (8, 8)).astype(np.float32), (w, h), interpolation=cv2.INTER_CUBIC)
        hor, zen, asp = (np.asarray(c, np.float32) for c in (self.sky_horizon, self.sky_zenith, self.asphalt))
        sky = (hor + sky_t[..., None] * (zen - hor)) * (1 - cloud_a[..., None]) + (235.0 * cloud_a)[..., None]
        ground = hor + (haze_a * mottle)[..., None] * (asp - hor)
        bg = np.where((sin_el > 0)[..., None], sky, ground)
        cv2.resize(np.clip(bg, 0, 255).astype(np.uint8), (cv.width, cv.height), dst=cv.image, interpolation=cv2.INTER_LINEAR)
        # id buffer: 1 below the horizon (l.p < 0)
        rect = np.array([[0, 0], [cv.width, 0], [cv.width, cv.height], [0, cv.height]], float) - 0.5
        below = clip_polygon(rect, -l[:2].astype(float), -float(l[2]))
        if len(below) >= 3:
            cv2.fillPoly(cv.ids, [np.rint(below * 16).astype(np.int32)], GROUND_ID, cv2.LINE_8, 4)

    # --- city layout ------------------------------------------------------------------------

    def layout(self, city: dict) -> None:
        """Sidewalk slabs, road markings and buildings of every block within ``extent`` of the anchor."""
        rng, c = self.rng, self.anchor
        road, walk, core, period = city["road"], city["walk"], city["core"], city["period"]
        self.road, self.walk, self.period = road, walk, period
        n = np.ceil(self.extent / period).astype(int) + 1
        i, j = np.meshgrid(np.arange(-n[0], n[0]), np.arange(-n[1], n[1]), indexing="ij")
        x0 = i.ravel() * period[0] + road / 2
        z0 = j.ravel() * period[1] + road / 2
        slabs = np.stack([x0, x0 + core[0] + 2 * walk, z0, z0 + core[1] + 2 * walk], axis=1)
        dist = np.hypot(np.maximum.reduce([slabs[:, 0] - c[0], np.zeros(len(slabs)), c[0] - slabs[:, 1]]),
                        np.maximum.reduce([slabs[:, 2] - c[2], np.zeros(len(slabs)), c[2] - slabs[:, 3]]))
        keep = dist <= self.extent
        slabs, dist, bi, bj = slabs[keep], dist[keep], i.ravel()[keep], j.ravel()[keep]
        # sidewalks: one slab per block, lighter than the road; their borders are the kerbs
        corners = _ground_rect(*slabs.T)
        polys, src = self.cv.polygons(corners)
        seen_from = self.c[[0, 2]]
        view_dist = np.hypot(np.maximum.reduce([slabs[:, 0] - seen_from[0], np.zeros(len(slabs)), seen_from[0] - slabs[:, 1]]),
                             np.maximum.reduce([slabs[:, 2] - seen_from[1], np.zeros(len(slabs)), seen_from[1] - slabs[:, 3]]))
        colors = self.haze(self.walk_color, view_dist)
        for poly, k in zip(polys, src):
            self.cv.fill([poly], _color(colors[k]))
        self.edges.add_rects(corners, AXIS_X, AXIS_Z, GROUND_ID, slabs[:, 1] - slabs[:, 0], slabs[:, 3] - slabs[:, 2])
        if self.anchored:
            self._road_patches()
        # road markings near the camera, one colour for the whole scene
        style = rng.integers(0, 3)
        near = dist < 140
        if near.any():
            quads = self.markings(slabs[near], bi[near], bj[near], style)
            self.cv.fill(self.cv.polygons(quads)[0], _color((230, 228, 220) if style != 1 else (226, 190, 70)))
            self.edges.add_rects(quads, AXIS_X, AXIS_Z, GROUND_ID, quads[:, 1, 0] - quads[:, 0, 0], quads[:, 2, 2] - quads[:, 1, 2])
        # buildings
        if len(slabs):
            self.buildings(*self.blocks(slabs + np.array([walk, -walk, walk, -walk])))

    def markings(self, slabs, bi, bj, style) -> np.ndarray:
        """(N, 4, 3) ground quads for blocks (B, 4) with grid indices bi, bj: lane lines and centre
        dashes (a solid centre line for style 2) on the roads west and south of each block, and
        often a crosswalk at its south-west corner."""
        rng, road, nb = self.rng, self.road, len(slabs)
        x0, x1, z0, z1 = slabs.T
        wdt = 0.15
        xc, zc = bi * self.period[0], bj * self.period[1]
        cross = rng.uniform(size=nb) < 0.7
        sw, sl = rng.uniform(0.4, 0.6, nb), rng.uniform(2.5, 4.0, nb)
        dash, gap = rng.uniform(2.0, 4.0, nb), rng.uniform(4.0, 8.0, nb)
        zstart = np.where(cross, z0 + sl + 1.3, z0 + 0.5)

        def runs(start, stop, step):  # like np.arange per block: (B, n) values and mask
            count = np.maximum(np.ceil((stop - start) / step), 0).astype(int)
            k = np.arange(max(1, count.max(initial=0)))
            return start[:, None] + k * step[:, None], k < count[:, None]

        rects = []  # (x0, x1, z0, z1) arrays
        xs, ok = runs(xc - road / 2 + 0.8, xc + road / 2 - 0.8 - sw, 2 * sw)  # crosswalk stripes along z
        ok &= cross[:, None]
        rects.append((xs[ok], (xs + sw[:, None])[ok], np.broadcast_to(z0[:, None] + 0.3, ok.shape)[ok],
                      np.broadcast_to(z0[:, None] + 0.3 + sl[:, None], ok.shape)[ok]))
        if style == 2:  # solid centre lines
            rects.append((xc - wdt / 2, xc + wdt / 2, zstart + 0.5, z1 - 1.0))
            rects.append((x0 + 1.0, x1 - 1.0, zc - wdt / 2, zc + wdt / 2))
        else:  # dashes on the z-road at x = xc and on the x-road at z = zc
            zs, ok = runs(zstart + 0.5, z1 - dash - 1.0, dash + gap)
            rects.append((np.broadcast_to(xc[:, None] - wdt / 2, ok.shape)[ok], np.broadcast_to(xc[:, None] + wdt / 2, ok.shape)[ok],
                          zs[ok], (zs + dash[:, None])[ok]))
            xs, ok = runs(x0 + 1.0, x1 - dash - 1.0, dash + gap)
            rects.append((xs[ok], (xs + dash[:, None])[ok], np.broadcast_to(zc[:, None] - wdt / 2, ok.shape)[ok],
                          np.broadcast_to(zc[:, None] + wdt / 2, ok.shape)[ok]))
        for off in (-road / 2 + 0.6, road / 2 - 0.6 - wdt):  # lane edge lines along the kerbs
            rects.append((xc + off, xc + off + wdt, zstart, z1 - 0.5))
            rects.append((x0 + 0.5, x1 - 0.5, zc + off, zc + off + wdt))
        return _ground_rect(*(np.concatenate([np.ravel(v) for v in c]) for c in zip(*rects)))

    def blocks(self, cores: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Split every block core (B, 4) [x0, x1, z0, z1] into nx x nz lots with jittered borders
        and put a building on each (rarely a rotated one, or none). Returns footprints (N, 4, 2)
        counter-clockwise in (x, z), heights (N,) and the VP labels of the sides (N, 4)."""
        rng = self.rng
        nb = len(cores)
        size = np.array([cores[0, 1] - cores[0, 0], cores[0, 3] - cores[0, 2]])  # the same for every block
        m = np.maximum(1, (size // 14).astype(int))
        n = np.stack([rng.integers(1, m[0] + 1, nb), rng.integers(1, m[1] + 1, nb)], axis=1)
        cuts = []
        for ax in range(2):  # (B, m + 1) lot borders as fractions: 0, (a + jitter) / n for a < n, then 1
            a = np.arange(1, m[ax] + 1)
            f = (a + rng.uniform(-0.25, 0.25, (nb, m[ax]))) / n[:, ax:ax + 1]
            cuts.append(np.concatenate([np.zeros((nb, 1)), np.where(a < n[:, ax:ax + 1], f, 1.0)], axis=1))
        bb, ia, ib = np.meshgrid(np.arange(nb), np.arange(m[0]), np.arange(m[1]), indexing="ij")
        bb, ia, ib = bb.ravel(), ia.ravel(), ib.ravel()
        valid = (ia < n[bb, 0]) & (ib < n[bb, 1])
        bb, ia, ib = bb[valid], ia[valid], ib[valid]
        cx, cz = cuts[0], cuts[1]
        x0, x1 = cores[bb, 0] + cx[bb, ia] * size[0], cores[bb, 0] + cx[bb, ia + 1] * size[0]
        z0, z1 = cores[bb, 2] + cz[bb, ib] * size[1], cores[bb, 2] + cz[bb, ib + 1] * size[1]
        k = len(bb)
        inset = np.where(rng.uniform(size=(k, 4)) < 0.55, 0.0, rng.uniform(0.3, 2.5, (k, 4))) + 0.15
        x0, x1, z0, z1 = x0 + inset[:, 0], x1 - inset[:, 1], z0 + inset[:, 2], z1 - inset[:, 3]
        kind = rng.uniform(size=k)
        block_h = np.exp(rng.uniform(np.log(8.0), np.log(45.0), nb))
        heights = np.clip(block_h[bb] * rng.uniform(0.7, 1.35, k), 6.0, 90.0)
        ok = (kind >= 0.06) & (x1 - x0 >= 4) & (z1 - z0 >= 4)
        feet = np.stack([np.stack([x0, z0], 1), np.stack([x1, z0], 1), np.stack([x1, z1], 1), np.stack([x0, z1], 1)], axis=1)
        labels = np.tile(np.array([AXIS_X, AXIS_Z, AXIS_X, AXIS_Z], np.int8), (k, 1))
        if self.clutter:
            for r in np.flatnonzero(ok & (kind > 0.9)):
                feet[r] = self._rotated_footprint(np.array([x0[r], x1[r], z0[r], z1[r]]))
                heights[r] = min(heights[r], 30.0)
                labels[r] = NO_VP
        return feet[ok], heights[ok], labels[ok]

    def _rotated_footprint(self, foot) -> np.ndarray:
        cx, cz = (foot[0] + foot[1]) / 2, (foot[2] + foot[3]) / 2
        half = min(foot[1] - foot[0], foot[3] - foot[2]) / 2
        a = self.rng.uniform(np.radians(12), np.radians(78))
        ext = half / (abs(np.cos(a)) + abs(np.sin(a)))  # fits the lot at any angle
        ex, ez = ext * self.rng.uniform(0.8, 1.0), ext * self.rng.uniform(0.7, 1.0)
        rot = np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
        return np.array([[-ex, -ez], [ex, -ez], [ex, ez], [-ex, ez]]) @ rot.T + np.array([cx, cz])

    def buildings(self, feet: np.ndarray, heights: np.ndarray, labels: np.ndarray) -> None:
        """Prisms on counter-clockwise (x, z) footprints (N, 4, 2): culled, then queued.
        labels (N, 4): VP index of the horizontal edges of side k (corner k to k+1)."""
        n = len(feet)
        bottom = np.concatenate([feet[:, :, :1], np.zeros((n, 4, 1)), feet[:, :, 1:]], axis=2)
        nxt = np.roll(bottom, -1, axis=1)  # side k runs from bottom[k] to nxt[k]
        top = bottom + heights[:, None, None] * UP
        q = self.cv.to_q(np.concatenate([bottom, top], axis=1))
        keep = ~_culled(q, self.cv)
        dist = _footprint_distance(feet, self.c[[0, 2]])
        normals = camera.unit(np.stack([nxt[..., 2] - bottom[..., 2], np.zeros((n, 4)), bottom[..., 0] - nxt[..., 0]], axis=-1))
        front = ((self.c - bottom) * normals).sum(axis=-1) > 0
        sides = np.stack([bottom, nxt, nxt + heights[:, None, None] * UP, top], axis=2)  # (N, 4 sides, 4, 3)
        for k in np.flatnonzero(keep):
            ids = np.array(self.new_ids(4))
            draw = lambda batch, k=k, ids=ids: self._draw_building(batch, k, bottom[k], nxt[k], normals[k], front[k], heights[k], labels[k], ids, dist[k])  # noqa: E731
            self.items.append(_Item(dist[k], sides[k][front[k]], ids[front[k]], [], draw))

    def _draw_building(self, batch, index, bottom, nxt, normals, front, height, labels, ids, dist) -> None:
        rng = np.random.default_rng([self.style_seed, index])
        base = _FACADES[rng.integers(len(_FACADES))] * rng.uniform(0.88, 1.1, 3)
        st = _facade_style(rng, height)
        shades = self.ambient + (1.0 - self.ambient) * np.maximum(0.0, normals @ self.sun)
        for k in range(4):  # adjacent faces need some contrast for their shared corner to show
            if abs(shades[k] - shades[(k + 1) % 4]) < 0.07:
                shades[(k + 1) % 4] -= 0.1
        up = height * UP
        self.edges.add(np.concatenate([nxt, bottom + up, bottom]), np.concatenate([nxt + up, nxt + up, nxt]),
                       np.concatenate([np.zeros(4, np.int8), labels, labels]),
                       np.tile(ids, 3), np.concatenate([np.roll(ids, -1), [-1] * 8]), scale=height)
        visible = np.flatnonzero(front)
        colors = base * shades[:, None]
        for k in visible:
            batch.add(np.array([[bottom[k], nxt[k], nxt[k] + up, bottom[k] + up]]), self.haze(colors[k], dist))
            if self.anchored:
                self._weathering(batch, index, k, bottom[k], nxt[k], height, colors[k], dist)
        # a multi-view scene gives each face its own stream, so that its windows do not depend on
        # which of the other faces this view sees
        face_rng = (lambda k: np.random.default_rng([self.style_seed, index, k])) if self.anchored else (lambda k: rng)
        parts = [self._facade_rects(face_rng(k), k, float(np.linalg.norm(nxt[k] - bottom[k])), height, st, bottom[k], nxt[k])
                 for k in visible]
        parts = [p for p in parts if p is not None]
        if not parts:
            return
        u0, u1, h0, h1, face, group = (np.concatenate(x) for x in zip(*parts))
        axis = camera.unit(nxt - bottom)[face]
        corners = (bottom[face][:, None] + np.stack([u0, u1, u1, u0], 1)[..., None] * axis[:, None]
                   + np.stack([h0, h0, h1, h1], 1)[..., None] * UP)
        self.edges.add_rects(corners, labels[face], VERTICAL, ids[face], u1 - u0, h1 - h0)
        # one colour group per (side, kind) in drawing order; every detail stands out from its
        # own face, so that its edges show
        fills = [None, st["frame_color"], *st["glass"], st["glass"][1], st["door"]]
        key = face * 8 + group
        order = np.argsort(key, kind="stable")
        keys, starts = np.unique(key[order], return_index=True)
        for kk, lo, hi in zip(keys, starts, np.append(starts[1:], len(order))):
            k, g = divmod(int(kk), 8)
            fill = colors[k] * st["ledge_tone"] if g == _BAND else fills[g]
            batch.add(corners[order[lo:hi]], self.haze(_contrast(fill, _luma(colors[k])), dist))

    def _weathering(self, batch, index, k, a, b, height, color, dist) -> None:
        """Multi-view scenes only: small patches of lighter and darker tone fixed on face k (from
        corner a to b), so that feature matching finds points that stay put from view to view."""
        rng = np.random.default_rng([self.style_seed, index, k, 1])
        width = float(np.linalg.norm(b - a))
        n = int(np.clip(width * height, 50, 3000))
        u0, h0 = rng.uniform(0, width, n), rng.uniform(0, height, n)
        u1, h1 = np.minimum(u0 + rng.uniform(0.1, 0.6, n), width), np.minimum(h0 + rng.uniform(0.1, 0.6, n), height)
        tone = rng.integers(0, 4, n)
        axis = camera.unit(b - a)
        quads = (a + np.stack([u0, u1, u1, u0], 1)[..., None] * axis + np.stack([h0, h0, h1, h1], 1)[..., None] * UP)
        for t, f in enumerate((0.72, 0.86, 1.14, 1.28)):
            batch.add(quads[tone == t], self.haze(np.clip(np.asarray(color) * f, 0, 255), dist))

    def _road_patches(self) -> None:
        """Multi-view scenes only: stains and patches on the camera's road near the anchor."""
        rng = np.random.default_rng([self.style_seed, 1 << 20])
        n, half = 1500, self.road / 2 - 0.1
        x0, z0 = rng.uniform(-half, half, n), self.anchor[2] + rng.uniform(-30.0, 60.0, n)
        x1, z1 = np.minimum(x0 + rng.uniform(0.1, 0.6, n), half), z0 + rng.uniform(0.1, 0.6, n)
        quads = _ground_rect(x0, x1, z0, z1)
        tone = rng.integers(0, 4, n)
        for t, f in enumerate((0.6, 0.8, 1.25, 1.5)):
            polys = self.cv.polygons(quads[tone == t])[0]
            if polys:
                self.cv.fill(polys, _color(np.clip(self.haze(self.asphalt * f, 15.0), 0, 255)))

    def _facade_rects(self, rng, k, width, height, st, a, b):
        """Facade rectangles of side k in facade coordinates (u along the side from its bottom
        corner a to b, h up): ledges, cornice, plinth, windows (maybe framed, in three glass
        tones), shop windows and a door. Returns (u0, u1, h0, h1, side, group) arrays or None."""
        cv = self.cv
        zmin = max(cv.near, float(np.min(cv.to_q(np.array([a, b]))[:, 2])))
        px_per_m = cv.focal_px / zmin  # the largest scale on this face
        if px_per_m * 0.3 < 1.0:
            return None
        nf = max(1, int((height - 0.8) // st["floor"]))
        nb = int((width - 0.8) // st["bay"])
        start = (width - nb * st["bay"]) / 2
        shop = st["shop"] and nb >= 1
        door = rng.integers(max(nb, 1))
        du0 = start + door * st["bay"] + (st["bay"] - 1.2) / 2
        # bands: a cornice, ledges at the floors, and a plinth that stops at the door
        lh = st["ledge"]
        ledges = np.arange(1, nf) * st["floor"] - lh / 2 if st["ledges"] else np.zeros(0)
        pl = [0.0, du0, du0 + 1.2, width] if shop else [0.0, width]
        u0 = [np.zeros(1 + len(ledges)), np.array(pl[0::2])]
        u1 = [np.full(1 + len(ledges), width), np.array(pl[1::2])]
        h0 = [np.concatenate([[height - st["cornice"]], ledges]), np.zeros(len(pl) // 2)]
        h1 = [np.concatenate([[height], ledges + lh]), np.full(len(pl) // 2, st["plinth"])]
        group = [np.full(len(h0[0]) + len(h0[1]), _BAND)]
        if nb >= 1 and px_per_m * st["win_w"] >= 1.5:
            # window grid, ground floor included unless it has shops
            k0 = 1 if shop else 0
            n = nb * (nf - k0)
            j, fl = np.arange(n) // (nf - k0) if nf > k0 else np.zeros(0, int), np.arange(n) % max(nf - k0, 1) + k0
            wu = start + j * st["bay"] + (st["bay"] - st["win_w"]) / 2
            wh0 = np.where(fl == 0, np.maximum(fl * st["floor"] + st["sill"], st["plinth"] + 0.3), fl * st["floor"] + st["sill"])
            ww, wh, fr = st["win_w"], st["win_h"], st["frame"]
            if fr > 0:
                u0.append(wu - fr), u1.append(wu + ww + fr), h0.append(wh0 - fr), h1.append(wh0 + wh + fr)
                group.append(np.full(n, _FRAME))
            u0.append(wu), u1.append(wu + ww), h0.append(wh0), h1.append(wh0 + wh)
            group.append(_GLASS + rng.integers(0, 3, n))
            if shop:  # shop windows and a door on the ground floor
                jj = np.delete(np.arange(nb), door)
                su0 = start + jj * st["bay"] + 0.25
                u0 += [su0, np.array([du0])]
                u1 += [su0 + st["bay"] - 0.5, np.array([du0 + 1.2])]
                h0 += [np.full(len(jj), st["plinth"] + 0.15), np.zeros(1)]
                h1 += [np.full(len(jj), st["floor"] - 0.6), np.array([2.3])]
                group += [np.full(len(jj), _SHOP), np.array([_DOOR])]
        group = np.concatenate(group)
        return (np.concatenate(u0), np.concatenate(u1), np.concatenate(h0), np.concatenate(h1),
                np.full(len(group), k), group)

    # --- clutter ----------------------------------------------------------------------------

    def street_furniture(self) -> None:
        """Lamp posts (some with signs) and trees along the kerbs of the camera's road (near the anchor)."""
        rng, c = self.rng, self.anchor
        road, walk = self.road, self.walk
        for side in (-1, 1):
            x = side * (road / 2 + 0.6)
            z = c[2] - 90.0 + rng.uniform(0, 10)
            while z < c[2] + 90.0:
                kind = rng.uniform()
                p = np.array([x, 0.0, z])
                if kind < 0.45:
                    self.pole(p)
                elif kind < 0.85:
                    self.tree(p + np.array([side * rng.uniform(0.3, walk - 0.6), 0, 0]))
                z += rng.uniform(9.0, 28.0)

    def _billboard_axis(self, p) -> np.ndarray:
        """Horizontal unit vector across the line of sight to p (camera-facing quads)."""
        v = p - self.c
        return camera.unit(np.array([v[2], 0.0, -v[0]]))

    def pole(self, p) -> None:
        """A lamp post (camera-facing quad, vertical sides) with a lamp and maybe a sign plate."""
        rng = self.rng
        dist = float(np.hypot(*(p - self.c)[[0, 2]]))
        h, w = rng.uniform(4.0, 8.0), rng.uniform(0.12, 0.25)
        sign = rng.uniform() < 0.5
        ang, tilt = rng.uniform(0, np.pi), (rng.uniform(-0.5, 0.5) if rng.uniform() < 0.4 else 0.0)
        sw, sh = rng.uniform(0.5, 1.4), rng.uniform(0.5, 1.2)
        col = np.array([60, 62, 66]) * rng.uniform(0.8, 1.3)
        sign_col = np.array([[200, 40, 40], [30, 90, 170], [230, 230, 225], [40, 130, 70]])[rng.integers(4)]
        if _culled(self.cv.to_q(np.array([[p, p + (h + 0.5) * UP]])), self.cv)[0]:
            return
        pid, sid = self.new_ids(2)
        axis = self._billboard_axis(p) * (w / 2)
        quad = np.array([p - axis, p + axis, p + axis + h * UP, p - axis + h * UP])
        lamp = (p + (h + 0.15) * UP, 0.3, pid)
        # a plate turned about the vertical (and maybe tilted): no Manhattan VP
        d_h = np.array([np.cos(ang), 0.0, np.sin(ang)])
        d_v = np.cos(tilt) * UP + np.sin(tilt) * np.cross(d_h, UP)
        o = p + (h * 0.6) * UP + 0.1 * np.cross(UP, d_h)
        plate = np.array([o - d_h * sw / 2, o + d_h * sw / 2, o + d_h * sw / 2 + d_v * sh, o - d_h * sw / 2 + d_v * sh])
        quads = np.array([quad, plate] if sign else [quad])

        def draw(batch):
            batch.add(quad[None], self.haze(col, dist))
            self.edges.add(quad[[0, 1]], quad[[3, 2]], VERTICAL, pid, scale=w)
            batch.add_disc(lamp[0], lamp[1], self.haze((235, 232, 200), dist))
            if sign:
                batch.add(plate[None], self.haze(sign_col, dist))
                self.edges.add_rects(plate[None], NO_VP, VERTICAL if tilt == 0.0 else NO_VP, sid, sw, sh)

        self.items.append(_Item(dist, quads, np.array([pid, sid][:len(quads)]), [lamp], draw))

    def tree(self, p) -> None:
        """A tapered trunk (no VP) and a crown of discs."""
        rng = self.rng
        dist = float(np.hypot(*(p - self.c)[[0, 2]]))
        h, r = rng.uniform(2.5, 4.5), rng.uniform(1.3, 2.6)
        blobs = p + (h + r) * UP + rng.normal(0, r * 0.5, (16, 3)) * np.array([1, 0.7, 1])
        radii = rng.uniform(0.3, 0.6, 16) * r
        greens = np.array([48, 92, 40]) * rng.uniform(0.55, 1.45, (16, 1)) * rng.uniform(0.9, 1.1, (16, 3))
        bw, tw = rng.uniform(0.25, 0.45), rng.uniform(0.12, 0.2)
        ext = np.array([p + r * np.array([s, 0, t]) + y * UP for s in (-1, 1) for t in (-1, 1) for y in (0, h + 2.5 * r)])
        if _culled(self.cv.to_q(ext[None]), self.cv)[0]:
            return
        (tid,) = self.new_ids(1)
        axis = self._billboard_axis(p)
        trunk = np.array([p - axis * bw / 2, p + axis * bw / 2, p + axis * tw / 2 + (h + r) * UP, p - axis * tw / 2 + (h + r) * UP])
        discs = [(b, rr, tid) for b, rr in zip(blobs, radii)]

        def draw(batch):
            batch.add(trunk[None], self.haze((84, 64, 48), dist))
            self.edges.add(trunk[[0, 1]], trunk[[3, 2]], NO_VP, tid, scale=tw)  # tapered: not vertical
            for (b, rr, _), g in zip(discs, greens):
                batch.add_disc(b, rr, self.haze(g, dist))

        self.items.append(_Item(dist - r, trunk[None], np.array([tid]), discs, draw))

    def draw_objects(self) -> None:
        """Painter's algorithm, far to near by horizontal distance to the footprint, in two
        passes: the occluders into the id buffer, then only the objects whose ids are left (the
        others are hidden) into the image."""
        items = sorted(self.items, key=lambda it: -it.dist)
        ids_pass = _Batch()
        for it in items:
            for quad, i in zip(it.quads, it.ids):
                ids_pass.add(quad[None], None, int(i))
            for center, radius, i in it.discs:
                ids_pass.add_disc(center, radius, None, i)
        ids_pass.draw(self.cv)
        seen = self.present = self.cv.present_ids(self.next_id)
        color_pass = _Batch()
        for it in items:
            if seen[it.ids].any() or any(seen[d[2]] for d in it.discs):
                it.draw(color_pass)
        color_pass.draw(self.cv)


# ---------------------------------------------------------------------------------------------
# Geometry helpers
# ---------------------------------------------------------------------------------------------


def _ground_rect(x0, x1, z0, z1) -> np.ndarray:
    """Axis-aligned rectangles on the ground, (4, 3) for scalars or (N, 4, 3) for (N,) arrays."""
    x0, x1, z0, z1 = np.broadcast_arrays(*(np.asarray(v, float) for v in (x0, x1, z0, z1)))
    zero = np.zeros_like(x0)
    return np.stack([np.stack([x0, zero, z0], -1), np.stack([x1, zero, z0], -1),
                     np.stack([x1, zero, z1], -1), np.stack([x0, zero, z1], -1)], axis=-2)


def _footprint_distance(feet: np.ndarray, c2: np.ndarray) -> np.ndarray:
    """Horizontal distance from the point c2 (2,) to each convex footprint outline (N, 4, 2)."""
    a, b = feet, np.roll(feet, -1, axis=1)
    ab = b - a
    t = np.clip(((c2 - a) * ab).sum(-1) / np.maximum((ab * ab).sum(-1), 1e-12), 0.0, 1.0)
    return np.linalg.norm(a + t[..., None] * ab - c2, axis=-1).min(axis=1)


def _culled(q: np.ndarray, cv: Canvas) -> np.ndarray:
    """(N,) True where all points of a set (N, P, 3) lie outside one frustum plane."""
    x, y, z = q[..., 0], q[..., 1], q[..., 2]
    return (z < cv.near).all(1) | (x < 0).all(1) | (y < 0).all(1) | (x > cv.width * z).all(1) | (y > cv.height * z).all(1)


def _facade_style(rng, height) -> dict:
    """Random facade parameters (metres) and colours of one building."""
    u = rng.uniform(size=15)
    floor = 2.9 + 1.1 * u[0]
    bay = 2.2 + 2.0 * u[1]
    glass = np.array([46, 60, 76]) * (0.7 + 0.6 * u[2])
    return dict(
        floor=floor, bay=bay, win_w=bay * (0.35 + 0.35 * u[3]), win_h=floor * (0.4 + 0.18 * u[4]), sill=floor * (0.22 + 0.1 * u[5]),
        ledges=u[6] < 0.55, ledge=0.15 + 0.2 * u[7], cornice=0.3 + 0.6 * u[8], plinth=0.3 + 0.5 * u[9],
        ledge_tone=0.72 if u[10] < 0.5 else 1.22, shop=u[11] < 0.45 and height > 8,
        frame=0.06 + 0.08 * u[12] if u[13] < 0.5 else 0.0,
        frame_color=np.array([226, 222, 214]) * (0.8 + 0.2 * u[14]),
        glass=[glass, glass * 1.5 + 20, np.array([214, 196, 140]) * (0.85 + 0.2 * u[2])],
        door=np.array([70, 48, 36]) * (0.7 + 0.7 * u[14]),
    )


# ---------------------------------------------------------------------------------------------
# Public API
# ---------------------------------------------------------------------------------------------


def render_scene(
    seed: int,
    width: int = 512,
    height: int = 512,
    pitch: float | None = None,
    roll: float | None = None,
    vfov: float | None = None,
    yaw: float | None = None,
    clutter: bool = True,
    *,
    ranges: CameraRanges = GSV_RANGES,
    noise: bool = True,
    min_edge_px: float = 10.0,
    extent_m: float = 240.0,
    edges: bool = True,
    position: np.ndarray | None = None,
) -> SyntheticScene:
    """Render one scene; the same seed always gives the same image and ground truth.

    Angles in radians; those left ``None`` are sampled from ``ranges`` (GSV protocol, yaw
    uniform). The camera values are drawn first whether given or not, so changing one of them
    keeps the same city. ``clutter`` adds non-Manhattan objects; ``noise`` adds blur and sensor
    noise; edges shorter than ``min_edge_px`` are dropped; ``extent_m`` is the city radius.
    ``edges=False`` skips the visibility test of the ground-truth edges (viewers that only show
    the image): the image and the camera are the same, ``edges_px`` is empty.

    ``position``: the camera centre (3,) in world metres (y down, the ground at y = 0) instead of
    the sampled one. The city is still laid out around the sampled centre, so renders of one seed
    from several positions (and angles) are views of ONE scene, as structure-from-motion needs
    (``multiview.render_views``); the sensor noise differs per view.
    """
    if width < 8 or height < 8:
        raise ValueError(f"image size must be at least 8x8, got {width}x{height}")
    rng = np.random.default_rng(seed)
    s_pitch, s_roll, s_yaw, s_vfov = sample_camera(rng, ranges)
    pitch = s_pitch if pitch is None else float(pitch)
    roll = s_roll if roll is None else float(roll)
    yaw = s_yaw if yaw is None else float(yaw)
    vfov = s_vfov if vfov is None else float(vfov)
    if not 0.0 < vfov < np.pi:
        raise ValueError(f"vfov must lie in (0, pi) radians, got {vfov}")

    focal_px = float(camera.focal_px_from_vfov(vfov, height))
    K = camera.intrinsics_px(focal_px, width, height)
    R = camera.rotation_world_to_camera(pitch, roll, yaw)
    # the city: roads along x and z every `period` metres; the camera stands on the road x = 0
    road, walk, core = rng.uniform(8.0, 16.0), rng.uniform(2.0, 4.5), rng.uniform(24.0, 70.0, 2)
    city = dict(road=road, walk=walk, core=core, period=core + road + 2 * walk)
    cam_height = rng.uniform(1.5, 2.6)
    anchor = np.array([rng.uniform(-1, 1) * (road / 2 - 1.2), -cam_height, rng.uniform(0.0, city["period"][1])])
    center = anchor if position is None else np.asarray(position, dtype=np.float64).reshape(3)
    canvas = Canvas(width, height, K, R, center)
    builder = _Builder(rng, canvas, clutter, extent_m, None if position is None else anchor)
    builder.background(K, R, float(-center[1]))
    builder.layout(city)
    if clutter:
        builder.street_furniture()
    builder.draw_objects()

    img = canvas.image
    if noise:
        sigma = rng.uniform(0.3, 1.0)
        img = cv2.GaussianBlur(img, (0, 0), sigma)
        amp = rng.uniform(1.0, 5.0) / 32.0
        tile = _noise_tile()
        oy, ox = rng.integers(0, 512, 2)
        if height > 512 or width > 512:
            reps = (int(np.ceil((height + oy) / 1024)), int(np.ceil((width + ox) / 1024)), 1)
            tile = np.tile(tile, reps)
        img = cv2.addWeighted(img, 1.0, tile[oy:oy + height, ox:ox + width], amp, -128.0 * amp)

    p0, p1, vp, owners, scale = builder.edges.arrays()
    if edges:
        segs, src = visible_edges(canvas, p0, p1, owners, scale, min_length_px=min_edge_px, present=builder.present)
    else:
        segs, src = np.zeros((0, 4)), np.zeros(0, dtype=np.int64)
    geo = camera.CameraGeometry(width, height, pitch, roll, vfov)
    k_n = camera.intrinsics_normalized(geo.focal_n)
    hvps = camera.unit(np.stack([k_n @ R @ EX, k_n @ R @ EZ]))
    return SyntheticScene(
        image=np.ascontiguousarray(img), K=K, R=R, pitch=pitch, roll=roll, yaw=yaw, vfov=vfov, focal_px=focal_px,
        zenith_vp=geo.zenith_vp, horizon=geo.horizon, horizontal_vps=hvps,
        edges_px=segs, edge_vp_index=vp[src].astype(np.int8), seed=int(seed), position=center.copy(),
    )
