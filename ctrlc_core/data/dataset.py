"""The torch ``Dataset`` and ``collate`` that feed CTRL-C, exactly like the official pipeline.

Per image (official ``GSVDataset.__getitem__``):
* the image, RGB, resized to the model size (default 512x512, aspect NOT kept, as official) and
  ImageNet-normalized;
* LSD segments (or the record's official line file), at least 10 px, normalized with the
  ORIGINAL image size, length-weighted sampled to 512 with a mask; optionally the near-vertical
  subset instead (official ``RETURN_VERT_LINES``);
* targets: zenith VP, horizon line, FoV, up vector, focal (normalized), pseudo horizontal VPs,
  and the line-classification labels computed by ``ctrlc_core.labels`` from those targets.

``keep_aspect=True`` instead scales the long side to the model size and pads the rest, with a
padding mask (True on padding) that the backbone and position embedding honour: wide and tall
photos keep their geometry, while the official squash stretches them. Line coordinates do not
depend on this choice: they are always normalized from the original image.

Samples are dicts of tensors and numpy arrays (the original image and pixel segments stay for
visualization); ``collate`` stacks what stacks.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import torch
from torch.utils.data import Dataset

from .. import camera
from .. import labels as LB
from .. import lines as L
from ..imagefile import truncation_problem
from .formats import DatasetFormatError, ImageRecord, read_line_file

IMAGENET_MEAN = np.array([0.485, 0.456, 0.406], np.float32)
IMAGENET_STD = np.array([0.229, 0.224, 0.225], np.float32)


class SampleError(RuntimeError):
    """An image that cannot be used; the message starts with its path."""


@dataclass(frozen=True)
class DatasetOptions:
    """input_size (W, H) of the network; num_lines sampled; min_length_px of segments;
    vertical_subset: feed the near-vertical subset (official option); keep_aspect: pad instead of
    squash; lsd_max_side: LSD on a copy no larger than this (pixels, None = full size);
    pseudo_vp_pairs: random pairs for pseudo horizontal VPs when the record has none;
    on_error: "raise" or "skip" (a bad sample is replaced by the next good one and counted)."""

    input_size: tuple[int, int] = (512, 512)
    num_lines: int = L.DEFAULT_NUM_SAMPLES
    min_length_px: float = L.DEFAULT_MIN_LENGTH_PX
    vertical_subset: bool = False
    vertical_angle_deg: float = L.DEFAULT_VERTICAL_ANGLE_DEG
    keep_aspect: bool = False
    lsd_max_side: int | None = 2048
    pseudo_vp_pairs: int = LB.DEFAULT_NUM_PAIRS
    on_error: str = "raise"


def read_rgb(path: Path) -> np.ndarray:
    """Image file -> (H, W, 3) uint8 RGB; raises SampleError naming the file."""
    if not Path(path).is_file():
        raise SampleError(f"{path}: file not found")
    problem = truncation_problem(path)
    if problem:
        raise SampleError(f"{path}: {problem}")
    image = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if image is None:
        raise SampleError(f"{path}: not a readable image")
    return image[:, :, ::-1].copy()


def prepare_image(image: np.ndarray, input_size: tuple[int, int], keep_aspect: bool) -> tuple[np.ndarray, np.ndarray]:
    """(H, W, 3) uint8 RGB -> ((3, h, w) float32 normalized, (h, w) bool padding mask)."""
    w_in, h_in = input_size
    h, w = image.shape[:2]
    if keep_aspect:
        s = min(w_in / w, h_in / h)
        rw, rh = max(1, round(w * s)), max(1, round(h * s))
        resized = cv2.resize(image, (rw, rh), interpolation=cv2.INTER_AREA if s < 1 else cv2.INTER_LINEAR)
        canvas = np.zeros((h_in, w_in, 3), np.float32)
        canvas[:rh, :rw] = (resized.astype(np.float32) / 255.0 - IMAGENET_MEAN) / IMAGENET_STD
        mask = np.ones((h_in, w_in), bool)
        mask[:rh, :rw] = False
    else:
        resized = cv2.resize(image, (w_in, h_in))  # official: cv2 default (bilinear), aspect not kept
        canvas = (resized.astype(np.float32) / 255.0 - IMAGENET_MEAN) / IMAGENET_STD
        mask = np.zeros((h_in, w_in), bool)
    return np.ascontiguousarray(canvas.transpose(2, 0, 1)), mask


def detect_segments_px(image: np.ndarray, min_length_px: float, max_side: int | None) -> np.ndarray:
    """LSD, on a downscaled copy when the image is larger than ``max_side``."""
    h, w = image.shape[:2]
    scale = 1.0 if max_side is None or max(h, w) <= max_side else max_side / max(h, w)
    return L.detect_segments_px(image, scale=scale, min_length_px=min_length_px)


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
        opt = self.options
        rec = self.records[index]
        image = read_rgb(rec.image_path)
        h, w = image.shape[:2]
        if rec.width is None or (rec.width, rec.height) != (w, h):
            rec.with_size(w, h)
        if rec.line_file is not None:
            segs_px = read_line_file(rec.line_file, opt.min_length_px)
        else:
            segs_px = detect_segments_px(image, opt.min_length_px, opt.lsd_max_side)
        if len(segs_px) == 0:
            raise SampleError(f"{rec.image_path}: no line segments of at least {opt.min_length_px:g} px")
        rng = np.random.default_rng([self.seed, index])
        segs = L.normalize_segments(segs_px, w, h)
        if opt.vertical_subset:
            keep = L.near_vertical_mask(segs, opt.vertical_angle_deg)
            if keep.sum() >= 2:
                segs, segs_px = segs[keep], segs_px[keep]
        sampled, mask, pick = L.sample_segments(segs, opt.num_lines, seed=rng)
        lines = L.segments_to_lines(sampled)
        pixel, pad_mask = prepare_image(image, opt.input_size, opt.keep_aspect)

        sample = {
            "image": torch.from_numpy(pixel),
            "image_mask": torch.from_numpy(pad_mask),
            "lines": torch.from_numpy(lines.astype(np.float32)),
            "line_mask": torch.from_numpy(mask),
            "segs": torch.from_numpy(sampled.astype(np.float32)),
            "org_img": image,
            "org_segs_px": np.where(mask[:, None], segs_px[np.maximum(pick, 0)], 0.0),
            "org_size": (h, w),
            "name": rec.name,
            "image_path": str(rec.image_path),
        }
        sample.update(self._targets(rec, lines, mask, segs, rng))
        return sample

    def _targets(self, rec: ImageRecord, lines: np.ndarray, mask: np.ndarray, all_segs: np.ndarray, rng) -> dict:
        """Geometric targets that exist for this record, and the labels they imply for the sampled
        lines. Pseudo horizontal VPs, when the record has none, come from all segments."""
        out = {"has": sorted(rec.has)}
        n = len(lines)
        zenith_labels = np.full(n, LB.IGNORE, np.int8)
        horizontal_labels = np.full(n, LB.IGNORE, np.int8)
        if rec.zenith_vp is not None and rec.horizon is not None:
            focal_n = None if rec.focal_px is None else rec.focal_px * camera.normalization_scale(rec.width, rec.height)
            hvps = rec.horizontal_vps
            if hvps is None or len(hvps) == 0:
                trace = LB.trace_labels(L.segments_to_lines(all_segs), L.segment_lengths(all_segs), rec.zenith_vp, rec.horizon,
                                        num_pairs=self.options.pseudo_vp_pairs, seed=rng)
                hvps = trace.horizontal_vps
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


def collate(samples: list[dict]) -> dict:
    """Stack tensors that every sample has; keep the rest as lists (original images, names...)."""
    out = {}
    for key in samples[0]:
        values = [s.get(key) for s in samples]
        if all(isinstance(v, torch.Tensor) for v in values) and len({tuple(v.shape) for v in values}) == 1:
            out[key] = torch.stack(values)
        else:
            out[key] = values
    return out
