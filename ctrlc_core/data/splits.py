"""Camera protocols and data splits: the one place a run's data is divided and drawn.

* Protocols: :class:`CameraRanges` (uniform ranges in degrees), ``PROTOCOLS`` (GSV: FoV 40-80°,
  SUN360: 40-90°; pitch -30..40°, roll -20..20°, as Lee et al.), :func:`sample_camera` (radians,
  the synthetic scenes' draw) and :func:`sample_view` (degrees rounded to 0.01°, or rows of an
  official list: the benchmark builder's and the panorama crops' draw).
* Splits: :func:`hash_splits` (by (seed, file name): a file added or removed moves that file
  alone), :func:`assign_splits` (the seeded shuffle of runs made before it), :func:`split_counts`.
* A run's held-out data: :func:`held_out_panoramas` (what ``config.json`` and every checkpoint
  record), :func:`held_out_difference` (what a resume checks) and :func:`validation_overlap`
  (the one-line refusal of a run that would validate on its training data).

Sources are duck-typed by their ``kind`` ("synthetic", "panos", "list"; ``data.sources``), so
this module imports no other of the package.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np


@dataclass(frozen=True)
class CameraRanges:
    """Uniform sampling ranges in degrees (the GSV protocol by default)."""

    vfov_deg: tuple[float, float] = (40.0, 80.0)
    pitch_deg: tuple[float, float] = (-30.0, 40.0)
    roll_deg: tuple[float, float] = (-20.0, 20.0)


GSV_RANGES = CameraRanges()

PROTOCOLS = {
    "gsv": CameraRanges(vfov_deg=(40.0, 80.0), pitch_deg=(-30.0, 40.0), roll_deg=(-20.0, 20.0)),
    "sun360": CameraRanges(vfov_deg=(40.0, 90.0), pitch_deg=(-30.0, 40.0), roll_deg=(-20.0, 20.0)),
}
SPLITS = ("train", "val", "test")


def sample_camera(rng: np.random.Generator, ranges: CameraRanges = GSV_RANGES) -> tuple[float, float, float, float]:
    """(pitch, roll, yaw, vfov) in radians: uniform over ``ranges``, yaw uniform in [-pi, pi)."""
    vfov = np.radians(rng.uniform(*ranges.vfov_deg))
    pitch = np.radians(rng.uniform(*ranges.pitch_deg))
    roll = np.radians(rng.uniform(*ranges.roll_deg))
    yaw = rng.uniform(-np.pi, np.pi)
    return float(pitch), float(roll), float(yaw), float(vfov)


def sample_view(rng: np.random.Generator, ranges: CameraRanges, params: np.ndarray | None = None) -> tuple[float, float, float, float]:
    """(vfov_deg, pitch_deg, roll_deg, yaw rad): from ``params`` rows when given, else uniform over
    ``ranges`` and rounded to 0.01°; yaw uniform in [-pi, pi)."""
    if params is not None:
        fov, pitch, roll = params[rng.integers(len(params))]
    else:
        fov, pitch, roll = (round(float(rng.uniform(*r)), 2) for r in (ranges.vfov_deg, ranges.pitch_deg, ranges.roll_deg))
    return float(fov), float(pitch), float(roll), float(rng.uniform(-np.pi, np.pi))


def split_counts(n: int, fractions) -> tuple[int, ...]:
    """Split n items by fractions (largest remainder), so the counts always sum to n."""
    f = np.asarray(fractions, float)
    raw = f / f.sum() * n
    counts = np.floor(raw).astype(int)
    for i in np.argsort(-(raw - counts), kind="stable")[: n - counts.sum()]:
        counts[i] += 1
    return tuple(int(c) for c in counts)


def hash_fraction(name: str, seed: int) -> float:
    """A number in [0, 1) fixed by (seed, file name) alone: where ``name`` falls in a split."""
    digest = hashlib.sha256(f"{int(seed)}\0{name}".encode()).digest()
    return int.from_bytes(digest[:8], "big") / 2.0**64


def hash_splits(names: list[str], fractions, seed: int) -> dict:
    """name -> "train" / "val" / "test" by :func:`hash_fraction` against the cumulative
    ``fractions``: each name's split depends on (seed, name) only, so adding or removing a file
    moves that file alone (the counts follow the fractions on average, not exactly). Every split
    with a positive fraction gets at least one name where there are enough names (for that, a
    small set can move one more file when it changes)."""
    f = np.asarray(fractions, dtype=np.float64)
    bounds = np.cumsum(f / f.sum())
    u = {n: hash_fraction(n, seed) for n in names}
    out = {n: SPLITS[min(int(np.searchsorted(bounds, u[n], side="right")), len(SPLITS) - 1)] for n in names}
    # a split with a share but no name (few files): the name hashing nearest its band moves there
    # from a split that keeps at least one; only such small sets lose the one-file-moves property
    lows = np.concatenate([[0.0], bounds[:-1]])
    for k in np.flatnonzero(f > 0):
        if SPLITS[k] in out.values():
            continue
        counts = {s: list(out.values()).count(s) for s in SPLITS}
        donors = [n for n in names if counts[out[n]] > 1]
        if donors:
            mid = (lows[k] + bounds[k]) / 2.0
            out[min(donors, key=lambda n: (abs(u[n] - mid), n))] = SPLITS[k]
    return out


def assign_splits(names: list[str], fractions, seed: int) -> dict:
    """name -> "train" / "val" / "test", a seeded shuffle cut by ``split_counts`` (the split of runs
    made before :func:`hash_splits`; a file added or removed moves others: kept for those runs)."""
    order = np.random.default_rng([seed, 1]).permutation(len(names))
    counts = split_counts(len(names), fractions)
    bounds = np.cumsum((0,) + counts)
    return {names[i]: SPLITS[int(np.searchsorted(bounds, k, side="right") - 1)] for k, i in enumerate(order)}


def held_out_panoramas(sources: list) -> dict:
    """{"panos:<resolved folder>": the file names it holds out for validation} of the panorama
    sources (the folder resolved, so that another spelling of it is the same source)."""
    return {f"panos:{Path(s.folder).resolve()}": [p.name for p in s.val] for s in sources if s.kind == "panos"}


def held_out_difference(saved: dict | None, now: dict) -> str | None:
    """One line on how the held-out panoramas ``now`` differ from a run's ``saved`` ones (None
    when they agree, or when the run recorded none: runs made before this record)."""
    if saved is None:
        return None
    parts = []
    for name in sorted(set(saved) | set(now)):
        before, after = set(saved.get(name, ())), set(now.get(name, ()))
        if before != after:
            added, gone = sorted(after - before), sorted(before - after)
            parts.append(f"{name}: " + "; ".join(x for x in (f"now also {', '.join(added)}" if added else "",
                                                              f"no longer {', '.join(gone)}" if gone else "") if x))
    if not parts:
        return None
    return ("the held-out panoramas differ from the run's (its validation would not be the same images, and some "
            "would have been trained on): " + " | ".join(parts))




def _built_panoramas(source) -> tuple[str, set] | None:
    """(resolved panorama folder, panorama names) of a benchmark-builder list (its
    ``build_report.json`` names the folder; rows are ``images/<panorama>/<crop>.jpg``), or None."""
    report = Path(source.path).parent / "build_report.json"
    try:
        info = json.loads(report.read_text()) if report.is_file() else None
    except (OSError, ValueError):
        return None
    pano_dir = info.get("pano_dir") if isinstance(info, dict) else None
    if not pano_dir:
        return None
    return str(Path(pano_dir).resolve()), {Path(r.name).parent.name for r in source.records if r.name}


def validation_overlap(train_sources: list, val_sources: list) -> str | None:
    """One line on how a run would validate on training data, or None. ``val_sources`` are the
    ``--val`` lists; caught:

    - a val list that shares images with a training list;
    - a val list of builder crops of panoramas that a training ``panos:`` source trains on, or
      that a training builder list of the same folder crops;
    - a training builder list with crops of panoramas that a ``panos:`` source of the same folder
      holds out for validation.
    """
    def key(path) -> str:
        return str(Path(path).resolve())

    train_lists = [s for s in train_sources if s.kind == "list"]
    panoramas = {key(s.folder): s for s in train_sources if s.kind == "panos"}
    built = [(s, b) for s in train_lists if (b := _built_panoramas(s)) is not None]
    for s, (folder, used) in built:
        if folder in panoramas:
            both = sorted(used & {p.stem for p in panoramas[folder].val})
            if both:
                return (f"`data=list:{s.path}` holds crops of {len(both)} panorama(s) that panos:{folder} holds out "
                        f"for validation (e.g. {both[0]}): it would validate on training panoramas")
    train_images = {key(r.image_path) for s in train_lists for r in s.records if r.image_path is not None}
    for v in val_sources:
        shared = sorted(str(r.image_path) for r in v.records if r.image_path is not None and key(r.image_path) in train_images)
        if shared:
            return (f"`val={v.path}` shares {len(shared)} image(s) with the training lists (e.g. {shared[0]}): "
                    "it would validate on training images")
        mine = _built_panoramas(v)
        if mine is None:
            continue
        folder, used = mine
        trained = [(f"panos:{folder}", {p.stem for p in panoramas[folder].train})] if folder in panoramas else []
        trained += [(f"list:{s.path}", names) for s, (f, names) in built if f == folder]
        for name, names in trained:
            both = sorted(used & names)
            if both:
                return (f"`val={v.path}` holds crops of {len(both)} panorama(s) that {name} trains on "
                        f"(e.g. {both[0]}): it would validate on training panoramas")
    return None


__all__ = ["GSV_RANGES", "PROTOCOLS", "SPLITS", "CameraRanges", "assign_splits", "hash_fraction", "hash_splits",
           "held_out_difference", "held_out_panoramas", "sample_camera", "sample_view", "split_counts", "validation_overlap"]
