"""Training data: sources of records, mixed with weights, every sample a pure function of
(seed, epoch, index), so a run can be resumed mid-epoch and split over ranks exactly.

Sources (``--data KIND[:PATH][:WEIGHT]`` on the command line, :func:`parse_source`):

* ``synthetic[:W]``: procedural street scenes rendered on the fly (``synthetic.render_scene``),
  exact ground truth and the TRUE horizontal VPs. Infinite; the validation scenes come from a
  seed stream the training never draws from.
* ``panos:DIR[:W]``: a folder of equirectangular panoramas cropped on the fly with random
  cameras (the ranges of ``benchmark_builder.PROTOCOLS``, yaw uniform) at one of
  ``crop_sizes``. Split BY PANORAMA (``benchmark_builder.hash_splits``: each file by (seed,
  name); ``SourceOptions.split="shuffle"`` keeps the older ``assign_splits`` of runs saved before
  it): training crops come only from the training panoramas, validation crops only from the
  held-out ones. Pseudo horizontal VPs are traced from all the crop's segments
  (``labels.pseudo_vp_trace``), as for the official lists.
* ``list:PATH[:W]``: any ground-truth file or folder ``formats.load_records`` reads (official
  GSV/SUN360 lists, a benchmark-builder CSV, York Urban, HLW, ECD); finite, cycled. Validation
  from a list only when given with ``--val list:PATH``.

A weight is the share of each epoch's samples that come from the source (exact counts,
largest remainder). Each sample carries ``sample_id``: how to find it again (the scene seed,
the panorama and camera, or the record's name).
"""

from __future__ import annotations

import itertools
from collections import OrderedDict
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from torch.utils.data import Dataset, DistributedSampler, Sampler

from .. import labels as LB
from .augment import Augmentation
from .dataset import CalibrationDataset, DatasetOptions, SampleError
from .formats import DatasetFormatError, ImageRecord, load_records
from .panorama import EquirectPanorama
from .records import PanoramaError, list_panoramas, panorama_crop_record, read_panorama, synthetic_record
from .splits import PROTOCOLS, CameraRanges, assign_splits, hash_fraction, hash_splits, sample_view, split_counts

SOURCE_KINDS = ("synthetic", "panos", "list")
# Seed-stream tags, so that no two uses of the run seed draw the same numbers.
_PLAN, _SCENE, _VAL_SCENE, _CROP, _VAL_CROP, _LINES, _SPLIT, _CROP_ORDER = range(8)
_AUGMENT = 8  # after the others, so that their streams do not move
_LINE_DROP = 9
PANORAMA_CACHE_BYTES = 512 * 2**20  # prepared panoramas kept per process (each DataLoader worker has its own)


class SourceError(ValueError):
    """A data source that cannot be used (bad spec, missing folder, no usable file); one line."""


@dataclass(frozen=True)
class SourceSpec:
    """kind: one of ``SOURCE_KINDS``; path: folder or file (None for synthetic); weight > 0."""

    kind: str
    path: str | None = None
    weight: float = 1.0

    def __str__(self) -> str:
        return ":".join([self.kind] + ([self.path] if self.path else []) + [f"{self.weight:g}"])


def parse_source(text: str) -> SourceSpec:
    """``synthetic[:W]``, ``panos:DIR[:W]`` or ``list:PATH[:W]`` -> :class:`SourceSpec`. A last
    part that parses as a number is the weight (paths may contain ``:``)."""
    kind, _, rest = str(text).partition(":")
    if kind not in SOURCE_KINDS:
        raise SourceError(f"data source {text!r}: kind must be one of {', '.join(SOURCE_KINDS)}")
    parts = rest.split(":") if rest else []
    weight = 1.0
    if parts:
        try:
            weight = float(parts[-1])
            parts = parts[:-1]
        except ValueError:
            pass
    path = ":".join(parts) or None
    if not np.isfinite(weight) or weight <= 0:
        raise SourceError(f"data source {text!r}: the weight must be a positive number")
    if kind == "synthetic" and path:
        raise SourceError(f"data source {text!r}: synthetic takes no path (synthetic[:WEIGHT])")
    if kind != "synthetic" and not path:
        raise SourceError(f"data source {text!r}: {kind} needs a path ({kind}:PATH[:WEIGHT])")
    return SourceSpec(kind, path, weight)


@dataclass(frozen=True)
class SourceOptions:
    """How sources make images. synthetic_size (W, H) of rendered scenes; crop_sizes: (W, H)
    choices for panorama crops; protocol: camera ranges (``PROTOCOLS``); val_fraction: share of
    the panoramas held out for validation; seed: of the split, the cameras and the scenes;
    split: how panoramas are held out, "hash" (``benchmark_builder.hash_splits``: each file by
    (seed, name), stable when files are added or removed) or "shuffle" (the older split, which
    runs made before it keep)."""

    synthetic_size: tuple[int, int] = (512, 512)
    crop_sizes: tuple[tuple[int, int], ...] = ((640, 640), (640, 480))
    protocol: str = "gsv"
    val_fraction: float = 0.15
    seed: int = 0
    split: str = "hash"  # "hash" (by seed and file name) or "shuffle" (runs made before it)

    @property
    def ranges(self) -> CameraRanges:
        return PROTOCOLS[self.protocol]


class SyntheticSource:
    """Rendered scenes; draw ``(epoch, i)`` renders scene seed ``[seed, epoch, i]`` hashed."""

    kind = "synthetic"  # SOURCE_KINDS
    finite = False

    def __init__(self, options: SourceOptions):
        self.options = options
        self.name = "synthetic"

    def _scene(self, seed: int) -> ImageRecord:
        return synthetic_record(seed, self.options.synthetic_size, ranges=self.options.ranges, name=f"synthetic:{seed}")

    def train_record(self, epoch: int, draw: int) -> ImageRecord:
        return self._scene(_seed(self.options.seed, _SCENE, epoch, draw))

    def val_records(self, n: int) -> list[ImageRecord]:
        return [self._scene(_seed(self.options.seed, _VAL_SCENE, k)) for k in range(n)]

    def describe(self) -> str:
        w, h = self.options.synthetic_size
        return f"synthetic scenes {w}x{h}, {self.options.protocol} cameras"


class PanoramaSource:
    """Random-camera crops of a panorama folder, split by panorama (module docstring)."""

    kind = "panos"  # SOURCE_KINDS
    finite = False

    def __init__(self, folder: str | Path, options: SourceOptions):
        self.options = options
        self.folder = Path(folder)
        if not self.folder.is_dir():
            raise SourceError(f"panos:{folder}: not a folder")
        usable, self.skipped = [], []
        for path in list_panoramas(self.folder):
            try:
                read_panorama(path)
                usable.append(path)
            except PanoramaError as err:
                self.skipped.append((str(path), str(err)))
        if len(usable) < 2:
            raise SourceError(f"panos:{folder}: {len(usable)} usable 2:1 panorama(s); need at least 2 (one to train, one to validate)")
        fractions = (1.0 - options.val_fraction, options.val_fraction, 0.0)
        if options.split == "hash":  # by (seed, name): a file added or removed moves that file alone
            split = hash_splits([p.name for p in usable], fractions, options.seed)
            self.train = [p for p in usable if split[p.name] == "train"]
            self.val = [p for p in usable if split[p.name] == "val"]
            if not self.val or not self.train:  # small folders: the highest hash validates, the rest trains
                by_hash = sorted(usable, key=lambda p: hash_fraction(p.name, options.seed))
                self.train, self.val = sorted(by_hash[:-1]), by_hash[-1:]
        else:  # "shuffle": the split of runs made before the hash split (their configs say nothing)
            split = assign_splits([p.name for p in usable], fractions, _seed(options.seed, _SPLIT))
            self.train = [p for p in usable if split[p.name] == "train"]
            self.val = [p for p in usable if split[p.name] == "val"]
            if not self.val or not self.train:  # tiny folders: one panorama each way
                self.train, self.val = usable[:-1], usable[-1:]
        self.name = f"panos:{self.folder}"
        self.cache_bytes = PANORAMA_CACHE_BYTES
        self._cache: OrderedDict[Path, EquirectPanorama] = OrderedDict()  # least recently used first

    def __getstate__(self) -> dict:
        return {**self.__dict__, "_cache": OrderedDict()}  # each DataLoader worker loads what it crops

    def cached_bytes(self) -> int:
        return sum(p.padded.nbytes for p in self._cache.values())

    def _pano(self, path: Path) -> EquirectPanorama:
        """The prepared panorama, from a cache of at most ``cache_bytes`` per process (least
        recently used out first; the one asked for always stays)."""
        pano = self._cache.pop(path, None) or EquirectPanorama(read_panorama(path))
        self._cache[path] = pano
        total = self.cached_bytes()
        while total > self.cache_bytes and len(self._cache) > 1:
            total -= self._cache.popitem(last=False)[1].padded.nbytes
        return pano

    def crop(self, path: Path, rng: np.random.Generator) -> ImageRecord:
        """One crop of panorama ``path`` with a camera drawn from ``rng`` (``sample_view`` over the
        protocol's ranges, then one of ``crop_sizes``): a record with exact ground truth."""
        fov, pitch, roll, yaw = sample_view(rng, self.options.ranges)
        w, h = self.options.crop_sizes[int(rng.integers(len(self.options.crop_sizes)))]
        name = f"pano:{path.name}:{w}x{h}:fov={fov:g}:pitch={pitch:g}:roll={roll:g}:yaw={np.degrees(yaw):.2f}"
        return panorama_crop_record(self._pano(path), (w, h), np.radians(fov), np.radians(pitch), np.radians(roll), yaw,
                                    name, panorama=path.name)

    def train_record(self, epoch: int, draw: int) -> ImageRecord:
        order = np.random.default_rng(_seed(self.options.seed, _CROP_ORDER, epoch)).permutation(len(self.train))
        pano = self.train[order[draw % len(self.train)]]
        return self.crop(pano, np.random.default_rng(_seed(self.options.seed, _CROP, epoch, draw)))

    def val_records(self, n: int) -> list[ImageRecord]:
        return [self.crop(self.val[k % len(self.val)], np.random.default_rng(_seed(self.options.seed, _VAL_CROP, k)))
                for k in range(n)]

    def describe(self) -> str:
        sizes = ", ".join(f"{w}x{h}" for w, h in self.options.crop_sizes)
        return (f"{self.folder}: {len(self.train)} training + {len(self.val)} held-out panoramas, crops {sizes}, "
                f"{self.options.protocol} cameras" + (f", {len(self.skipped)} unusable file(s) skipped" if self.skipped else ""))


class RecordSource:
    """A finite list of records (``formats.load_records``), cycled in a fresh order per epoch."""

    kind = "list"  # SOURCE_KINDS
    finite = True

    def __init__(self, path: str | Path, options: SourceOptions):
        self.options = options
        try:
            self.format, self.records = load_records(path)
        except (DatasetFormatError, OSError) as err:
            raise SourceError(f"list:{path}: {err}") from err
        if not self.records:
            raise SourceError(f"list:{path}: no images")
        self.name = f"list:{path}"
        self.path = str(path)

    def __len__(self) -> int:
        return len(self.records)

    def train_record(self, epoch: int, draw: int) -> ImageRecord:
        order = np.random.default_rng(_seed(self.options.seed, _PLAN, epoch, len(self.records))).permutation(len(self.records))
        rec = self.records[order[draw % len(self.records)]]
        if not rec.name:
            rec.name = str(rec.image_path)
        return rec

    def val_records(self, n: int) -> list[ImageRecord]:
        return self.records[: n or None]

    def describe(self) -> str:
        return f"{self.path}: {len(self.records)} images ({self.format})"


def make_source(spec: SourceSpec, options: SourceOptions):
    """:class:`SourceSpec` -> its source object (raises :class:`SourceError`)."""
    if spec.kind == "synthetic":
        return SyntheticSource(options)
    if spec.kind == "panos":
        return PanoramaSource(spec.path, options)
    return RecordSource(spec.path, options)


def _seed(*parts: int) -> int:
    """One 63-bit seed from a tuple of non-negative ints (numpy's SeedSequence hashing).
    SeedSequence pads its entropy with zeros, so ``(s, tag, e)`` and ``(s, tag, e, 0)`` are the
    same stream: a tag used with two numbers of parts must never have a trailing 0 in the longer
    one (``_PLAN``: a list's order appends its length, never 0; ``tests/test_sources.py`` checks
    that the streams the sources draw from are distinct). The hashing itself stays as it was, so that the
    panorama split and the data of earlier runs do not move."""
    return int(np.random.SeedSequence([int(p) for p in parts]).generate_state(2, np.uint64)[0] >> np.uint64(1))


class MixedDataset(Dataset):
    """``epoch_size`` samples per epoch drawn from ``sources`` with ``weights``.

    Key ``(e, i)`` (epoch, index; a plain ``i`` means epoch 0) maps to draw ``j`` of source
    ``s`` through a plan seeded by (seed, e): exact counts per source, shuffled. The epoch
    travels with the key (``EpochSampler``), so DataLoader workers can persist across epochs.
    The sample is ``CalibrationDataset.load_record`` of the source's record, its lines sampled
    with ``[seed, e, i]``; ``sample_id`` names it. ``keep_images=False`` drops the full-size
    image copies (``org_img``, ``org_segs_px``) that training does not need, so workers ship
    less. A sample that fails (e.g. a crop of plain sky without segments) is replaced by the
    next draw of the same source, deterministically. ``augment`` (``augment.Augmentation``)
    changes each training image's working copy before its segments are detected, seeded by
    ``[seed, e, i]`` too (records with their own line files keep their pixels in place: no
    geometric op). ``line_dropout``: the probability, drawn per key with ``[seed, e, i]``, that a
    sample's line tokens are all masked (:func:`drop_lines`).
    """

    def __init__(self, sources: list, weights: list[float], epoch_size: int, options: DatasetOptions,
                 seed: int = 0, keep_images: bool = False, retries: int = 8, augment: Augmentation | None = None,
                 line_dropout: float = 0.0):
        if not 0.0 <= line_dropout <= 1.0:
            raise ValueError(f"line_dropout must lie in [0, 1], got {line_dropout}")
        if len(sources) != len(weights) or not sources:
            raise ValueError("need one weight per source and at least one source")
        if epoch_size < 1:
            raise ValueError(f"epoch_size must be at least 1, got {epoch_size}")
        self.sources, self.weights = list(sources), [float(w) for w in weights]
        self.epoch_size, self.seed, self.keep_images, self.retries = int(epoch_size), int(seed), keep_images, retries
        self.augment = augment or Augmentation()
        self.line_dropout = float(line_dropout)
        self.data = CalibrationDataset([], options, seed)
        self._plans: dict[int, tuple[np.ndarray, np.ndarray]] = {}

    def __len__(self) -> int:
        return self.epoch_size

    def counts(self) -> list[int]:
        """Samples per source in one epoch."""
        return list(split_counts(self.epoch_size, self.weights))

    def plan(self, epoch: int) -> tuple[np.ndarray, np.ndarray]:
        """(source (n,), draw (n,)) of every index of ``epoch``."""
        if epoch not in self._plans:
            counts = self.counts()
            src = np.random.default_rng(_seed(self.seed, _PLAN, epoch)).permutation(np.repeat(np.arange(len(counts)), counts))
            draw = np.zeros(len(src), np.int64)
            for s in range(len(counts)):
                draw[src == s] = np.arange(counts[s])
            self._plans = {epoch: (src, draw)}
        return self._plans[epoch]

    def __getitem__(self, key) -> dict:
        epoch, index = (int(key[0]), int(key[1])) if isinstance(key, tuple) else (0, int(key))
        src, draw = self.plan(epoch)
        s, j = int(src[index]), int(draw[index])
        source, err = self.sources[s], None
        for k in range(self.retries):
            # a retry: an infinite source draws a fresh camera / scene, a finite list the next record
            # of this epoch's order (j + k * epoch_size could land on the same record again)
            rec = source.train_record(epoch, j + k if source.finite else j + k * self.epoch_size)
            try:
                augment = None
                if self.augment:
                    aug_rng = np.random.default_rng(_seed(self.seed, _AUGMENT, epoch, index, k))
                    augment = lambda rgb, geometric, r=aug_rng: self.augment(rgb, r, geometric=geometric)  # noqa: E731
                sample = self.data.load_record(rec, np.random.default_rng(_seed(self.seed, _LINES, epoch, index, k)), index,
                                               augment=augment)
            except (SampleError, DatasetFormatError) as e:
                err = e
                warnings.warn(f"skipped {rec.name}: {e}", stacklevel=2)
                continue
            sample["sample_id"] = rec.name
            if self.line_dropout and np.random.default_rng(_seed(self.seed, _LINE_DROP, epoch, index)).random() < self.line_dropout:
                drop_lines(sample)
            if not self.keep_images:
                sample.pop("org_img", None)
                sample.pop("org_segs_px", None)
            return sample
        raise SampleError(f"{source.name}: {self.retries} draws in a row unusable (last: {err})")


def drop_lines(sample: dict) -> dict:
    """Mask every line token of a ``CalibrationDataset`` sample in place: lines and segments 0,
    ``line_mask`` False, both line labels ``labels.IGNORE`` (the line losses leave it out:
    ``losses.with_lines``); the geometric targets stay, so the sample trains the heads from the
    image alone. Returns the sample."""
    for key in ("lines", "segs"):
        sample[key] = torch.zeros_like(sample[key])
    sample["line_mask"] = torch.zeros_like(sample["line_mask"])
    for key in ("vline_labels", "hline_labels"):
        sample[key] = torch.full_like(sample[key], LB.IGNORE)
    if "org_segs_px" in sample:
        sample["org_segs_px"] = np.zeros_like(sample["org_segs_px"])
    return sample


class EpochSampler(Sampler):
    """Keys ``(epoch, index)`` for :class:`MixedDataset`: this rank's share of a seeded shuffle
    of the epoch (``DistributedSampler`` semantics: rank r takes every world-th index, the tail
    dropped so all ranks take the same number), after skipping the first ``skip`` keys (to
    resume mid-epoch). ``set_epoch`` picks the shuffle."""

    def __init__(self, size: int, rank: int = 0, world: int = 1, seed: int = 0):
        self.sampler = DistributedSampler(range(size), num_replicas=world, rank=rank, shuffle=True, seed=seed, drop_last=True)
        self.epoch, self.skip = 0, 0

    def set_epoch(self, epoch: int, skip: int = 0) -> None:
        self.epoch, self.skip = int(epoch), int(skip)
        self.sampler.set_epoch(self.epoch)

    def __len__(self) -> int:
        return len(self.sampler) - self.skip

    def __iter__(self):
        return ((self.epoch, i) for i in itertools.islice(iter(self.sampler), self.skip, None))


__all__ = [
    "EpochSampler", "MixedDataset", "PanoramaSource", "RecordSource", "SOURCE_KINDS", "SourceError", "SourceOptions", "SourceSpec",
    "SyntheticSource", "make_source", "parse_source",
]
