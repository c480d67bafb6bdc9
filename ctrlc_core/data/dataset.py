"""The torch ``Dataset`` and ``collate`` that feed CTRL-C, exactly like the official pipeline.

Per image (official ``GSVDataset.__getitem__``), through the same preprocessing as inference
(``ctrlc_core.preprocess``), so training and inference cannot drift apart:
* the image, RGB, resized to the model size (default 512x512, aspect NOT kept, as official) and
  ImageNet-normalized (``keep_aspect=True`` pads instead, with a padding mask);
* LSD segments (or the record's official line file), at least 10 px, normalized with the
  ORIGINAL image size, length-weighted sampled to 512 with a mask; optionally the near-vertical
  subset instead (official ``RETURN_VERT_LINES``);
* targets: zenith VP, horizon line, FoV, up vector, focal (normalized), pseudo horizontal VPs
  (from ALL segments, also with the near-vertical subset), and the line-classification labels
  computed by ``ctrlc_core.labels`` from those targets.

Samples are dicts of tensors and numpy arrays (the working copy of the image and the pixel
segments stay for visualization). ``collate`` stacks what stacks; a target that only some samples
of a batch have (e.g. York Urban mixed with horizon-only HLW) is zero-filled, with a per-sample
``has_<target>`` mask that the losses honour.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np
import torch
from torch.utils.data import Dataset

from .. import camera
from .. import labels as LB
from .. import lines as L
from ..imageio import ImageError, LoadedImage, as_loaded_image
from ..preprocess import PreprocessOptions, detect_segments, preprocess
from .formats import DatasetFormatError, ImageRecord, read_line_file

# Geometric targets and their per-sample shapes (collate zero-fills a missing one and masks it).
TARGET_SHAPES = {"zvp": (3,), "hvps": (2, 3), "focal": (1,), "up_vector": (3,), "hl": (3,), "fovy": (1,), "rp": (2,)}


class SampleError(RuntimeError):
    """An image that cannot be used; the message starts with its path."""


@dataclass(frozen=True)
class DatasetOptions(PreprocessOptions):
    """The preprocessing (every field of :class:`~ctrlc_core.preprocess.PreprocessOptions`: input
    size, line slots, minimum length, keep-aspect, near-vertical subset, working-copy size; its
    ``seed`` is not used: samples are seeded by (dataset seed, index)) plus
    pseudo_vp_pairs: random pairs for pseudo horizontal VPs when the record has none;
    on_error: "raise" or "skip" (a bad sample is replaced by the next good one and counted)."""

    pseudo_vp_pairs: int = LB.DEFAULT_NUM_PAIRS
    on_error: str = "raise"


class CalibrationDataset(Dataset):
    """``ImageRecord``s -> CTRL-C inputs and targets. ``seed`` makes line sampling deterministic
    per (seed, index); pass a new seed per epoch for fresh samples."""

    def __init__(self, records: list[ImageRecord], options: DatasetOptions = DatasetOptions(), seed: int = 0):
        if options.on_error not in ("raise", "skip"):
            raise ValueError(f"on_error must be 'raise' or 'skip', got {options.on_error!r}")
        self.records = list(records)
        self.options = options
        self.seed = seed
        self.skipped: dict[str, str] = {}  # path -> reason, for on_error="skip"

    def __len__(self) -> int:
        return len(self.records)

    def skip_report(self) -> str:
        """One line for the end of a run: how many images were skipped and why (first few)."""
        if not self.skipped:
            return "skipped 0 images"
        first = "; ".join(list(self.skipped.values())[:3])
        more = f" (+{len(self.skipped) - 3} more)" if len(self.skipped) > 3 else ""
        return f"skipped {len(self.skipped)} of {len(self.records)} images: {first}{more}"

    def __getitem__(self, index: int) -> dict:
        if self.options.on_error == "raise":
            return self.load(index)
        for k in range(len(self.records)):
            i = (index + k) % len(self.records)
            try:
                return self.load(i)
            except (SampleError, DatasetFormatError) as err:
                key = str(self.records[i].image_path)
                if key not in self.skipped:
                    self.skipped[key] = str(err)
                    warnings.warn(f"skipped {err}", stacklevel=2)
        raise SampleError("no usable sample in the dataset")

    def load(self, index: int) -> dict:
        """The sample of record ``index``, its line sampling seeded by (dataset seed, index)."""
        return self.load_record(self.records[index], np.random.default_rng([self.seed, index]), index)

    def _prepare(self, rec: ImageRecord, rng: np.random.Generator, augment=None):
        """The record's image (augmented when asked), its segments and the line sample drawn from
        ``rng`` -> (loaded, Prepared, all segments normalized (M, 4))."""
        opt = self.options
        try:
            loaded = as_loaded_image(rec.image if rec.image is not None else rec.image_path, opt.max_side)
        except ImageError as err:
            raise SampleError(str(err)) from err
        if augment is not None:  # on the working copy: the strengths mean the same on any file size
            loaded = LoadedImage(augment(loaded.rgb, rec.line_file is None), loaded.width, loaded.height, loaded.path)
        w, h = loaded.width, loaded.height
        if rec.width is None or (rec.width, rec.height) != (w, h):
            rec.with_size(w, h)
        segs_px = read_line_file(rec.line_file, opt.min_length_px) if rec.line_file is not None else detect_segments(loaded, opt)
        if len(segs_px) == 0:
            raise SampleError(f"{rec.image_path or rec.name}: no line segments of at least {opt.min_length_px:g} px")
        p = preprocess(loaded, opt, rng=rng, segments_px=segs_px)
        return loaded, p, L.normalize_segments(p.segments_px, w, h)

    def _trace(self, rec: ImageRecord, all_segs: np.ndarray, rng: np.random.Generator) -> LB.PseudoVPTrace:
        """The pseudo-VP trace training labels with (``labels.pseudo_vp_trace`` on all segments)."""
        return LB.pseudo_vp_trace(all_segs, rec.zenith_vp, rec.horizon, focal_n=_focal_n(rec),
                                  num_pairs=self.options.pseudo_vp_pairs, seed=rng)

    def label_trace(self, rec: ImageRecord, rng: np.random.Generator) -> tuple:
        """What :meth:`load_record` labels a record without horizontal VPs with, for the same
        ``rng``: -> (Prepared (the line slots), PseudoVPTrace). The label stepper shows this, so
        its stages are training's (the same segments, sample, seed and focal)."""
        if rec.zenith_vp is None or rec.horizon is None:
            raise ValueError(f"{rec.name or rec.image_path}: no zenith VP and horizon to label with")
        _, p, all_segs = self._prepare(rec, rng)
        return p, self._trace(rec, all_segs, rng)

    def load_record(self, rec: ImageRecord, rng: np.random.Generator, index: int = -1, augment=None) -> dict:
        """The sample of any record (e.g. one made on the fly by ``data.sources``), its line
        sampling and pseudo VPs drawn from ``rng``; ``index`` is stored as the sample's index.
        ``augment(rgb, geometric) -> rgb``: changes the working copy of the image before its
        segments are detected (``data.augment``; ``geometric`` is False for records with their own
        line files)."""
        loaded, p, all_segs = self._prepare(rec, rng, augment)
        w, h = loaded.width, loaded.height
        sampled = np.where(p.mask[:, None], all_segs[np.maximum(p.index, 0)], 0.0)
        sample = {
            "image": torch.from_numpy(p.pixels),
            "image_mask": torch.from_numpy(p.image_mask),
            "lines": torch.from_numpy(p.lines),
            "line_mask": torch.from_numpy(p.mask),
            "segs": torch.from_numpy(sampled.astype(np.float32)),
            "org_img": loaded.rgb,
            "org_segs_px": p.sampled_segments_px,
            "org_size": (h, w),
            "name": rec.name,
            "image_path": None if rec.image_path is None else str(rec.image_path),
            "index": index,
        }
        sample.update(self._targets(rec, p.lines.astype(np.float64), p.mask, all_segs, rng))
        return sample

    def _targets(self, rec: ImageRecord, lines: np.ndarray, mask: np.ndarray, all_segs: np.ndarray, rng) -> dict:
        """Geometric targets that exist for this record, and the labels they imply for the sampled
        lines. Pseudo horizontal VPs, when the record has none, come from all segments."""
        out = {"has": sorted(rec.has)}
        n = len(lines)
        zenith_labels = np.full(n, LB.IGNORE, np.int8)
        horizontal_labels = np.full(n, LB.IGNORE, np.int8)
        if rec.zenith_vp is not None and rec.horizon is not None:
            focal_n = _focal_n(rec)
            hvps = rec.horizontal_vps
            if hvps is None or len(hvps) == 0:
                hvps = self._trace(rec, all_segs, rng).horizontal_vps
            zenith_labels[mask] = LB.convergence_labels(lines[mask], rec.zenith_vp)[:, 0]
            horizontal_labels[mask] = LB.label_against_any(lines[mask], hvps)
            hvps2 = np.zeros((2, 3))
            hvps2[: min(2, len(hvps))] = np.asarray(hvps)[:2]
            if len(hvps) == 1:
                hvps2[1] = hvps2[0]
            out.update(
                zvp=torch.tensor(rec.zenith_vp, dtype=torch.float32),
                hvps=torch.tensor(hvps2, dtype=torch.float32),
                num_hvps=min(2, len(hvps)),
            )
            if focal_n is not None:
                out.update(focal=torch.tensor([focal_n], dtype=torch.float32),
                           up_vector=torch.tensor(camera.up_from_zenith_vp(rec.zenith_vp, focal_n), dtype=torch.float32))
        if rec.horizon is not None:
            out["hl"] = torch.tensor(rec.horizon, dtype=torch.float32)
        if rec.vfov is not None:
            out["fovy"] = torch.tensor([rec.vfov], dtype=torch.float32)
        if rec.pitch is not None and rec.roll is not None:
            out["rp"] = torch.tensor([rec.roll, rec.pitch], dtype=torch.float32)  # official order
        out["vline_labels"] = torch.from_numpy(zenith_labels)
        out["hline_labels"] = torch.from_numpy(horizontal_labels)
        return out


def _focal_n(rec: ImageRecord) -> float | None:
    """The record's normalized focal: its focal in pixels, else its FoV; None without either."""
    if rec.focal_px is not None:
        return float(rec.focal_px * camera.normalization_scale(rec.width, rec.height))
    if rec.vfov is not None:
        return float(camera.focal_normalized_from_vfov(rec.vfov, rec.width, rec.height))
    return None


def collate(samples: list[dict]) -> dict:
    """Stack tensors that every sample has; keep the rest as lists (images, names...). Each
    geometric target of ``TARGET_SHAPES`` present in any sample is stacked with zeros where a
    sample lacks it, and ``has_<target>`` (B,) bool says which samples have it."""
    out = {}
    keys = list(dict.fromkeys(k for s in samples for k in s))
    for key in keys:
        values = [s.get(key) for s in samples]
        if key in TARGET_SHAPES:
            present = torch.tensor([v is not None for v in values])
            zero = torch.zeros(TARGET_SHAPES[key])
            out[key] = torch.stack([zero if v is None else v.reshape(TARGET_SHAPES[key]).float() for v in values])
            out[f"has_{key}"] = present
        elif all(isinstance(v, torch.Tensor) for v in values) and len({tuple(v.shape) for v in values}) == 1:
            out[key] = torch.stack(values)
        else:
            out[key] = values
    return out
