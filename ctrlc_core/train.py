"""The training engine: ONE loop for one CPU, one GPU or N GPUs / nodes (``torchrun`` + DDP).

    ctrlc train --config cpu-small --data synthetic:1 --data panos:DIR:2 --out out/run
    torchrun --nproc_per_node 8 -m apps.cli train --config paper --data list:gsv_train.csv --precision bf16

The loop is DETR's (and the official CTRL-C ``main.py``): AdamW with a backbone and a rest
parameter group, StepLR drops, gradient clipping, :class:`~ctrlc_core.losses.CTRLCCriterion`
on every decoder layer. Around it:

* Config (``train_config.py``, plain Python, re-exported here): :class:`TrainConfig`, presets in
  :data:`RECIPES` (``paper``, ``cpu-small``), every
  field (and every ``model.<ModelConfig field>``) overridable by ``KEY=VALUE`` strings
  (:func:`apply_overrides`). The resolved config is written to ``<out>/config.json`` and into
  every checkpoint (``train_config``).
* Data: ``data.sources`` (synthetic scenes, panorama crops split by panorama, ground-truth
  lists; mixed with weights). Every sample is a pure function of (seed, epoch, index), so a
  resumed run sees exactly the batches the uninterrupted one would have seen.
* Distributed: under ``torchrun`` (``WORLD_SIZE`` > 1) the process group is initialised (gloo
  on CPU, nccl on CUDA), the model wrapped in ``DistributedDataParallel``, each rank draws its
  share of every epoch (``EpochSampler``), and the step's loss terms are averaged over ranks
  (``all_reduce``) before they are logged. ``batch_size`` is GLOBAL: each of N ranks takes
  ``batch_size / N``, so a recipe means the same on 1 or N devices. Only rank 0 writes the log,
  the checkpoints and runs validation and the hooks.
* Precision: ``bf16`` runs the forward under ``torch.autocast(device, torch.bfloat16)`` on CPU
  and CUDA; the losses are float32 (``losses.py``), the weights and the optimizer float32. Where
  the device has no bf16 kernels (``precision.bf16_support``: an AVX2-only CPU, where autocast
  would be emulated about 100x slower) the run trains in fp32 and the log says so
  (``Trainer.precision``, the "start" record's ``precision``).
* Checkpoints (``<out>/last.pth``, ``<out>/best.pth``): ``model.checkpoint.save_checkpoint``
  (atomic: a temporary file, then a rename), readable by ``load_model`` (``ctrlc calibrate
  --checkpoint``); ``last.pth`` also holds the optimizer, scheduler, every rank's RNG states
  (python, numpy, torch, CUDA), epoch and step, so ``resume=`` continues to the same weights.
  SIGINT / SIGTERM finish the current step, save and return (``status="interrupted"``); a second
  SIGINT aborts. A non-finite loss or gradient norm stops before the weights change, with
  :class:`NonFiniteLossError` naming the batch's sample ids; the last good checkpoint stays.
* Logging: a tqdm bar (loss, lr) and ``<out>/log.jsonl``, one JSON object per line: ``kind``
  "train" (every loss term, per decoder layer, the total, both lrs, images/s, data wait), "eval"
  (validation metrics), "checkpoint", "note", "stop"; and ``<out>/previews/`` (``preview_store``):
  the hooks' validation previews of every evaluation, so that a view can replay the run.
* Hooks: objects with any of ``on_step(StepInfo)``, ``on_eval(EvalInfo)``,
  ``on_checkpoint(CheckpointInfo)``, called on rank 0 with plain data (dataclasses below). They
  run in the training thread: a live viewer should hand the payload to a bounded queue and
  return. The engine imports no viewer.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import random
import signal
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
import torch.distributed as dist
from torch.nn.parallel import DistributedDataParallel
from torch.utils.data import DataLoader

from . import camera
from . import metrics as M
from .calibration import Calibration
from .data.dataset import CalibrationDataset, SampleError, collate
from .data.formats import DatasetFormatError
from .data.sources import (EpochSampler, MixedDataset, PanoramaSource, RecordSource, SourceError, make_source, parse_source,
                           validation_overlap)
from .evaluate import evaluate_predictions
from .jsonable import json_ready, read_jsonl
from .losses import CTRLCCriterion, LossWeights
from .model import CTRLC, build_model
from .model.checkpoint import save_checkpoint
from .model.official import read_checkpoint
from .precision import PrecisionError, resolve_precision
from .preview_store import PreviewWriter, preview_calibration
from .train_config import (PRECISIONS, RECIPES, TrainConfig, TrainError, _parse_value, apply_overrides,  # noqa: F401 (re-exported)
                           config_from_dict, validate)

TERM_NAMES = tuple(LossWeights().by_name())  # loss_zvp, loss_fovy, loss_hl, loss_vline_ce, loss_hline_ce, loss_consistency


class NonFiniteLossError(RuntimeError):
    """Training stopped at a non-finite loss or gradient norm. ``step``, ``sample_ids`` (every
    rank's batch), ``checkpoint``: the last good checkpoint (None if none was written yet)."""

    def __init__(self, message: str, step: int, sample_ids: list[str], checkpoint: str | None):
        super().__init__(message)
        self.step, self.sample_ids, self.checkpoint = step, sample_ids, checkpoint


# ---------------------------------------------------------------------------------------------
# Hook payloads (plain data; shapes and units documented)
# ---------------------------------------------------------------------------------------------


@dataclass
class StepInfo:
    """After an optimizer step (every ``log_every`` steps). step: optimizer steps so far (all
    epochs); epoch, step_in_epoch (steps done in this epoch), steps_per_epoch; loss: the
    weighted total, terms: every unweighted loss term (``loss_zvp`` = last decoder layer,
    ``loss_zvp_0`` = layer 0, ...), both averaged over the steps since the last call and over
    ranks; lr: {"lr", "lr_backbone"} the last step used; images_per_s over all ranks (data loading included);
    data_wait: the fraction of that time spent waiting for the data loader; world_size."""

    step: int
    epoch: int
    step_in_epoch: int
    steps_per_epoch: int
    loss: float
    terms: dict
    lr: dict
    images_per_s: float
    data_wait: float
    world_size: int


@dataclass
class SamplePreview:
    """One fixed validation sample and what the network makes of it now (numpy, CPU).

    sample_id: how to find it again (``data.sources``); image: (H, W, 3) uint8 RGB, the working
    copy the lines were detected on (original size unless above ``max_side``); width, height:
    ORIGINAL size in pixels. Ground truth: camera: ``CameraGeometry`` (pitch, roll, vfov in
    radians) or None where the source has no full camera (e.g. horizon-only lists); zenith_vp
    (3,) and horizon (3,) normalized homogeneous, or None. Per decoder layer (L layers, last =
    final): layers["zvp"] (L, 3) unit VP, layers["fovy"] (L,) radians, layers["hl"] (L, 3) unit
    line, all normalized coordinates of the original image; layers["vline"], layers["hline"]
    (L, N) sigmoid scores of the N line slots. segments_px: (N, 4) the slot's segment
    [x0, y0, x1, y1] in original pixels (zeros on padding); line_mask: (N,) bool valid slots;
    vline_labels, hline_labels: (N,) int8 ground-truth classes (1 converges, 0 does not,
    -1 ignored). calibration: the final layer's :class:`Calibration` (pitch, roll, FoV,
    horizon in pixels; the ``ctrlc calibrate`` result)."""

    sample_id: str
    image: np.ndarray
    width: int
    height: int
    camera: camera.CameraGeometry | None
    zenith_vp: np.ndarray | None
    horizon: np.ndarray | None
    layers: dict
    segments_px: np.ndarray
    line_mask: np.ndarray
    vline_labels: np.ndarray
    hline_labels: np.ndarray
    calibration: Calibration


@dataclass
class EvalInfo:
    """After a validation pass. full: True before the first step and at epoch ends (all
    validation samples), False for the cheap previews every ``preview_every`` steps (the
    preview samples only). metrics: flat
    {name: float}: ``horizon_auc`` (0..1), ``up_error_deg_median`` / ``_mean``, the same for
    zenith, pitch, roll and FoV (degrees), ``horizon_error_median`` (/H), ``vline_accuracy``,
    ``hline_accuracy`` (0..1), ``loss`` and its terms, ``layer{i}/horizon_auc`` and
    ``layer{i}/up_error_deg_median`` per decoder layer, ``n``; samples: up to 8
    :class:`SamplePreview`, always the same ones, in the same order."""

    step: int
    epoch: int
    full: bool
    metrics: dict
    samples: list


@dataclass
class CheckpointInfo:
    """After a checkpoint was written. path; reason: "periodic", "epoch", "best", "interrupted",
    "final"; step, epoch; metrics: the latest validation metrics (may be empty)."""

    path: Path
    reason: str
    step: int
    epoch: int
    metrics: dict


@dataclass
class TrainResult:
    """What :func:`train` returns (on rank 0; other ranks get the same without metrics). status:
    "done", "interrupted", "max_steps" or "time_limit"; checkpoint: ``last.pth``."""

    status: str
    step: int
    epoch: int
    run_dir: Path
    checkpoint: Path | None
    metrics: dict


# ---------------------------------------------------------------------------------------------
# Pieces
# ---------------------------------------------------------------------------------------------


def standard_backbone_file(backbone: str) -> str:
    """File name torchvision caches the ImageNet weights of ``backbone`` under (its V1 weights,
    the ones DETR and CTRL-C start from), read from torchvision's weight enum (no download)."""
    import torchvision

    enum = getattr(torchvision.models, f"ResNet{backbone.removeprefix('resnet')}_Weights")
    return enum.IMAGENET1K_V1.url.rsplit("/", 1)[-1]


def resolve_backbone_weights(cfg: TrainConfig) -> tuple[str | None, str]:
    """(path or None, one-line note): ``backbone_weights``, else torchvision's cache
    (``torch.hub.get_dir()/checkpoints/<standard file>``) if the file is already there, else
    random init. Never downloads."""
    backbone = cfg.model_config().backbone
    if cfg.backbone_weights:
        p = Path(cfg.backbone_weights)
        if not p.is_file():
            raise TrainError(f"--backbone-weights {p}: file not found")
        return str(p), f"backbone {backbone}: ImageNet weights from {p}"
    cached = Path(torch.hub.get_dir()) / "checkpoints" / standard_backbone_file(backbone)
    if cached.is_file():
        return str(cached), f"backbone {backbone}: ImageNet weights from torchvision's cache {cached}"
    return None, (f"backbone {backbone}: random init (no --backbone-weights, and no {cached.name} in "
                  f"{cached.parent}); nothing is downloaded")


def param_groups(model: CTRLC, cfg: TrainConfig) -> list[dict]:
    """AdamW groups as DETR: the trainable backbone parameters at ``lr_backbone``, the rest at ``lr``."""
    rest = [p for n, p in model.named_parameters() if not n.startswith("backbone") and p.requires_grad]
    backbone = [p for n, p in model.named_parameters() if n.startswith("backbone") and p.requires_grad]
    return [{"params": rest, "lr": cfg.lr, "name": "lr"}, {"params": backbone, "lr": cfg.lr_backbone, "name": "lr_backbone"}]


class LRSchedule:
    """lr factor at optimizer step ``s``: linear warm-up over ``warmup`` steps, times ``gamma``
    for every drop epoch reached (epoch = s // steps_per_epoch). A class, not a lambda, so
    ``LambdaLR.state_dict`` stores it."""

    def __init__(self, steps_per_epoch: int, drops, gamma: float, warmup: int):
        self.steps_per_epoch, self.drops, self.gamma, self.warmup = steps_per_epoch, tuple(drops), gamma, warmup

    def __call__(self, s: int) -> float:
        warm = min(1.0, (s + 1) / self.warmup) if self.warmup else 1.0
        return warm * self.gamma ** sum(s // self.steps_per_epoch >= d for d in self.drops)


def rng_state() -> dict:
    """This process's python, numpy, torch (and CUDA) RNG states, in types ``torch.load(...,
    weights_only=True)`` accepts."""
    kind, keys, pos, has_gauss, gauss = np.random.get_state()
    return {"python": random.getstate(), "numpy": [kind, keys.tolist(), pos, has_gauss, gauss],
            "torch": torch.get_rng_state(), "cuda": torch.cuda.get_rng_state_all() if torch.cuda.is_available() else []}


def set_rng_state(state: dict) -> None:
    v, internal, gauss = state["python"]
    random.setstate((v, tuple(internal), gauss))
    kind, keys, pos, has_gauss, g = state["numpy"]
    np.random.set_state((kind, np.asarray(keys, np.uint32), pos, has_gauss, g))
    torch.set_rng_state(state["torch"])
    if state.get("cuda") and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda"])


def _worker_init(_worker_id: int) -> None:
    """DataLoader workers: one torch thread (OpenCV runs serially, see :func:`epoch_batches`),
    and Ctrl-C is the training process's business."""
    torch.set_num_threads(1)
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def epoch_batches(loader: DataLoader):
    """``iter(loader)``. The first call forks the persistent workers, with OpenCV's thread pool
    switched off in this process meanwhile: the pool does not survive a fork (a worker that
    touches it can hang), and with 0 threads inherited the workers run OpenCV serially, never
    touching it. (Spawned workers avoid the fork but abort at exit in C++ static destructors.)"""
    if loader.num_workers == 0 or getattr(loader, "_iterator", None) is not None:
        return iter(loader)
    import cv2

    n = cv2.getNumThreads()
    cv2.setNumThreads(0)
    try:
        return iter(loader)
    finally:
        cv2.setNumThreads(n)


def _to_device(batch: dict, device: torch.device) -> dict:
    return {k: (v.to(device, non_blocking=True) if isinstance(v, torch.Tensor) else v) for k, v in batch.items()}


def _forward(model, batch: dict, precision: str, device: torch.device):
    """The network on a collated batch (autocast for bf16)."""
    image_mask = batch["image_mask"] if bool(batch["image_mask"].any()) else None
    with torch.autocast(device.type, dtype=torch.bfloat16, enabled=precision == "bf16"):
        return model(batch["image"], batch["lines"], batch["line_mask"], image_mask=image_mask)


class _Dist:
    """rank, world, local rank and device of this process; initialises the process group under
    torchrun (``WORLD_SIZE`` > 1) unless the caller did; ``close`` undoes only what it did."""

    def __init__(self, device: str):
        self.own_group = False
        if not dist.is_initialized() and int(os.environ.get("WORLD_SIZE", "1")) > 1:
            cuda = device == "cuda" or (device == "auto" and torch.cuda.is_available())
            if cuda:
                torch.cuda.set_device(int(os.environ.get("LOCAL_RANK", "0")))
            dist.init_process_group("nccl" if cuda else "gloo")
            self.own_group = True
        self.active = dist.is_initialized()
        self.rank = dist.get_rank() if self.active else 0
        self.world = dist.get_world_size() if self.active else 1
        self.local_rank = int(os.environ.get("LOCAL_RANK", self.rank))
        if device == "cuda" and not torch.cuda.is_available():
            raise TrainError("device cuda requested but CUDA is not available")
        use_cuda = device == "cuda" or (device == "auto" and torch.cuda.is_available())
        self.device = torch.device("cuda", self.local_rank % max(1, torch.cuda.device_count())) if use_cuda else torch.device("cpu")

    def all_reduce_mean(self, t: torch.Tensor) -> torch.Tensor:
        if self.active and self.world > 1:
            dist.all_reduce(t)
            t /= self.world
        return t

    def gather(self, obj) -> list:
        if not (self.active and self.world > 1):
            return [obj]
        out = [None] * self.world
        dist.all_gather_object(out, obj)
        return out

    def barrier(self) -> None:
        if self.active and self.world > 1:
            dist.barrier()

    def close(self) -> None:
        if self.own_group:
            dist.destroy_process_group()


def _drop_torn_tail(path: Path) -> None:
    """A log whose writer was killed mid-line ends without a newline: cut that torn line off
    before appending, so that it never ends up inside the log (``read_jsonl`` refuses that)."""
    try:
        with open(path, "rb+") as fh:
            data = fh.read()
            if data and not data.endswith(b"\n"):
                fh.truncate(data.rfind(b"\n") + 1)
    except FileNotFoundError:
        pass


class _Log:
    """Rank 0's JSONL log (appends; one object per line, flushed) and one-line notes."""

    def __init__(self, path: Path | None, echo):
        if path is not None:
            _drop_torn_tail(path)
        self.fh = open(path, "a", encoding="utf-8") if path is not None else None
        self.echo = echo

    def write(self, kind: str, **fields) -> None:
        if self.fh is not None:
            self.fh.write(json.dumps(json_ready({"kind": kind, "time": time.time(), **fields}), allow_nan=False) + "\n")
            self.fh.flush()

    def note(self, message: str) -> None:
        self.write("note", message=message)
        if self.echo is not None:
            self.echo(message)

    def close(self) -> None:
        if self.fh is not None:
            self.fh.close()


class _Stop:
    """SIGINT / SIGTERM -> a stop request at the end of the current step; a second SIGINT aborts."""

    def __init__(self):
        self.requested = None
        self.saved = {}

    def _handle(self, signum, frame):
        if self.requested and signum == signal.SIGINT:
            raise KeyboardInterrupt
        self.requested = signal.Signals(signum).name

    def __enter__(self):
        if threading_main():
            for s in (signal.SIGINT, signal.SIGTERM):
                self.saved[s] = signal.signal(s, self._handle)
        return self

    def __exit__(self, *exc):
        for s, h in self.saved.items():
            signal.signal(s, h)


def threading_main() -> bool:
    import threading

    return threading.current_thread() is threading.main_thread()


# ---------------------------------------------------------------------------------------------
# Validation
# ---------------------------------------------------------------------------------------------


def held_out_panoramas(sources: list) -> dict:
    """{"panos:<resolved folder>": the file names it holds out for validation} of the panorama
    sources (the folder resolved, so that another spelling of it is the same source)."""
    return {f"panos:{Path(s.folder).resolve()}": [p.name for p in s.val] for s in sources if isinstance(s, PanoramaSource)}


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


@dataclass
class _ValSet:
    """Prepared validation samples (the records, the dataset samples) and their batches."""

    records: list
    samples: list

    def batches(self, size: int, limit: int | None = None):
        samples = self.samples[:limit] if limit else self.samples
        for i in range(0, len(samples), size):
            yield i, collate(samples[i:i + size])


def build_val_set(cfg: TrainConfig, sources: list, val_lists: list, log: _Log) -> _ValSet:
    """The fixed validation samples: ``val_size`` per synthetic / panorama source of ``data``
    (reserved scene seeds, crops of held-out panoramas) and the first ``val_size`` of each ``val`` list. Samples
    that cannot be used are left out with a note. The first ``preview_samples`` keep their image."""
    records = []
    if cfg.val_size > 0:
        for source in sources:
            if not isinstance(source, RecordSource):  # training lists never validate
                records.extend(source.val_records(cfg.val_size))
        for source in val_lists:
            records.extend(source.val_records(cfg.val_size))
    data = CalibrationDataset([], cfg.dataset_options(), cfg.seed)
    kept, samples = [], []
    for k, rec in enumerate(records):
        try:
            s = data.load_record(rec, np.random.default_rng([cfg.seed, 99, k]), k)
        except (SampleError, DatasetFormatError) as err:
            log.note(f"validation: left out {rec.name or rec.image_path}: {err}")
            continue
        s["sample_id"] = rec.name or str(rec.image_path)
        if len(samples) >= cfg.preview_samples:
            s.pop("org_img", None)
        rec.image = None  # the sample holds what is needed
        kept.append(rec)
        samples.append(s)
    return _ValSet(kept, samples)


def _layer_arrays(out, i: int) -> dict:
    """Per-layer numpy outputs of sample ``i`` of a batch: zvp (L,3), fovy (L,), hl (L,3), vline/hline (L,N)."""
    lay = out.layers
    f = lambda t: t.detach().float().cpu().numpy()  # noqa: E731
    return {"zvp": f(lay["zvp"][:, i]), "fovy": f(lay["fovy"][:, i, 0]), "hl": f(lay["hl"][:, i]),
            "vline": f(lay["vline_logits"][:, i, :, 0].sigmoid()), "hline": f(lay["hline_logits"][:, i, :, 0].sigmoid())}


def _calibration(layers: dict, layer: int, sample: dict) -> Calibration:
    h, w = sample["org_size"]
    return preview_calibration(layers, layer, w, h, sample["sample_id"])


@torch.no_grad()
def validate_model(model: CTRLC, val: _ValSet, cfg: TrainConfig, device: torch.device, criterion: CTRLCCriterion,
                   limit: int | None = None, precision: str | None = None) -> tuple[dict, list]:
    """Run ``model`` (eval mode, no grad) over the validation samples (the first ``limit``) in
    ``precision`` (default ``cfg.precision``) -> (flat metrics of :class:`EvalInfo`, per-sample
    per-layer arrays)."""
    precision = precision or cfg.precision
    was_training = model.training
    model.eval()
    per_sample, losses = [], []
    try:
        for _, batch in val.batches(max(1, cfg.batch_size), limit):
            batch = _to_device(batch, device)
            out = _forward(model, batch, precision, device)
            total, terms = criterion(out, batch)
            n = len(batch["sample_id"])
            losses.append((n, float(total), {k: float(v) for k, v in terms.items() if k in TERM_NAMES}))
            per_sample.extend(_layer_arrays(out, i) for i in range(n))
    finally:
        model.train(was_training)
    samples, records = val.samples[: len(per_sample)], val.records[: len(per_sample)]
    n_layers = len(per_sample[0]["zvp"]) if per_sample else 0
    metrics: dict = {"n": len(per_sample)}
    for layer in range(n_layers):
        preds = [_calibration(a, layer, s) for a, s in zip(per_sample, samples)]
        # line accuracy comes from the samples' own labels below, intervals are not logged
        summary = evaluate_predictions(preds, records, line_labels=False, intervals=False).summary
        metrics[f"layer{layer}/horizon_auc"] = summary["horizon_auc"]
        metrics[f"layer{layer}/up_error_deg_median"] = summary["up_error_deg"]["median"]
    if per_sample:
        metrics["horizon_auc"] = summary["horizon_auc"]
        metrics["horizon_error_median"] = summary["horizon_error"]["median"]
        for key in ("up", "zenith", "pitch", "roll", "fov"):
            for stat in ("mean", "median"):
                metrics[f"{key}_error_deg_{stat}"] = summary[f"{key}_error_deg"][stat]
        for name in ("vline", "hline"):
            scores = np.concatenate([a[name][-1][s["line_mask"].numpy()] for a, s in zip(per_sample, samples)])
            labels = np.concatenate([s[f"{name}_labels"].numpy()[s["line_mask"].numpy()] for s in samples])
            metrics[f"{name}_accuracy"] = M.line_classification_accuracy(scores, labels)["accuracy"]
        count = sum(n for n, _, _ in losses)
        metrics["loss"] = sum(n * t for n, t, _ in losses) / count
        for key in losses[0][2]:
            metrics[key] = sum(n * t[key] for n, _, t in losses) / count
    return metrics, per_sample


def previews(val: _ValSet, per_sample: list, limit: int) -> list:
    """:class:`SamplePreview` of the first ``limit`` validation samples."""
    out = []
    for a, s, rec in list(zip(per_sample, val.samples, val.records))[:limit]:
        h, w = s["org_size"]
        cam = camera.CameraGeometry(w, h, rec.pitch, rec.roll, rec.vfov) if None not in (rec.pitch, rec.roll, rec.vfov) else None
        out.append(SamplePreview(
            sample_id=s["sample_id"], image=s.get("org_img"), width=w, height=h, camera=cam,
            zenith_vp=rec.zenith_vp, horizon=rec.horizon, layers=a, segments_px=s["org_segs_px"],
            line_mask=s["line_mask"].numpy(), vline_labels=s["vline_labels"].numpy(), hline_labels=s["hline_labels"].numpy(),
            calibration=_calibration(a, -1, s)))
    return out


# ---------------------------------------------------------------------------------------------
# The run
# ---------------------------------------------------------------------------------------------


def _call(hooks, name: str, payload) -> None:
    for h in hooks:
        fn = getattr(h, name, None)
        if fn is not None:
            fn(payload)


def resume_path(path: str | os.PathLike) -> Path:
    """A checkpoint file, or a run folder (its ``last.pth``)."""
    p = Path(path)
    return p / "last.pth" if p.is_dir() else p


def load_resume_config(path: str | os.PathLike, notes: list | None = None) -> TrainConfig:
    """The training config saved in a checkpoint (``train_config``), brought up to date by
    :func:`config_from_dict` (its one-line notes appended to ``notes``); raises TrainError."""
    p = resume_path(path)
    if not p.is_file():
        raise TrainError(f"--resume {path}: no checkpoint at {p}")
    try:
        ckpt = read_checkpoint(p)
    except Exception as err:
        raise TrainError(f"--resume {p}: not a readable checkpoint ({type(err).__name__})") from None
    if not isinstance(ckpt, dict) or "train_config" not in ckpt or "optimizer" not in ckpt:
        raise TrainError(f"--resume {p}: not a training checkpoint of ctrlc train (no optimizer state)")
    return config_from_dict(ckpt["train_config"], notes)



# ---------------------------------------------------------------------------------------------
# A finished run, read back: its command line and the summary of its log (for exported weights)
# ---------------------------------------------------------------------------------------------


def _flag_value(key: str, value) -> str:
    """A TrainConfig value as ``ctrlc train`` parses it back (``_parse_value``)."""
    if key in ("input_size", "synthetic_size"):
        return "x".join(str(v) for v in value)
    if key == "crop_sizes":
        return ",".join("x".join(str(v) for v in s) for s in value)
    if isinstance(value, (tuple, list)):
        return ",".join(str(v) for v in value)
    if isinstance(value, bool):
        return "true" if value else "false"
    return str(value)


def train_command(train_config: dict, recipe: str | None = None) -> str:
    """The ``ctrlc train`` command line that gives ``train_config`` (a ``TrainConfig.to_dict``):
    ``--config RECIPE`` (default: the recipe named like the config's model, else ``paper``), each
    ``--data`` / ``--val``, ``--out``, then ``--FIELD VALUE`` for every field that differs from the
    recipe and ``--set model.K=V`` for the model overrides (``progress`` left out: display only)."""
    import shlex

    cfg = config_from_dict(dict(train_config))
    recipe = recipe or (cfg.model if cfg.model in RECIPES else "paper")
    base = RECIPES[recipe]
    parts = ["ctrlc", "train", "--config", recipe]
    for spec in cfg.data:
        parts += ["--data", spec]
    for spec in cfg.val:
        parts += ["--val", spec]
    parts += ["--out", cfg.out]
    for f in dataclasses.fields(TrainConfig):
        if f.name in ("data", "val", "out", "progress", "model_overrides"):
            continue
        ours, theirs = getattr(cfg, f.name), getattr(base, f.name)
        if ours != theirs:
            parts += [f"--{f.name.replace('_', '-')}", _flag_value(f.name, ours)]
    for k, v in sorted(cfg.model_overrides.items()):
        parts += ["--set", f"model.{k}={_flag_value(k, v)}"]
    return shlex.join(parts)



def run_files(source: str | os.PathLike) -> tuple[Path, Path | None, Path | None]:
    """A run folder or a checkpoint file -> (checkpoint, log.jsonl, config.json): for a folder its
    ``best.pth`` (best validation horizon AUC; ``last.pth`` when there is none); for a file, the
    ``log.jsonl`` / ``config.json`` beside it. None where a file is absent; raises TrainError when
    there is no checkpoint."""
    p = Path(source)
    if p.is_dir():
        ckpt = next((p / n for n in ("best.pth", "last.pth") if (p / n).is_file()), None)
        if ckpt is None:
            raise TrainError(f"{p}: no best.pth or last.pth in this run folder")
    elif p.is_file():
        ckpt = p
    else:
        raise TrainError(f"{p}: no such run folder or checkpoint")
    log, config = ckpt.parent / "log.jsonl", ckpt.parent / "config.json"
    return ckpt, (log if log.is_file() else None), (config if config.is_file() else None)

def summarize_log(path: str | os.PathLike) -> dict:
    """The summary of a run's ``log.jsonl``: ``steps`` and ``epoch`` reached, ``images_seen``
    (steps x the global batch of the ``start`` row's config), ``wall_s`` (the sum over the run's
    segments, each from its ``start`` / ``resume`` row to its last row), ``images_per_s`` (median
    of the logged windows), ``final_train`` (the loss terms of the last ``train`` row, final
    decoder layer), ``best_val`` (the ``eval`` row with the highest ``val/horizon_auc``, keys
    without ``val/``), ``last_val``, ``evals``, ``notes`` (each ``note`` message once, e.g. the
    backbone's init) and ``stop`` (the reason of the last ``stop`` row, None if the log just ends).
    Raises OSError / ValueError for an unreadable log."""
    rows = read_jsonl(path)  # a torn last line (a run killed mid-write) is left out
    if not rows:
        raise ValueError(f"{path}: empty log")
    start = next((r for r in rows if r.get("kind") == "start"), None)
    batch = (start or {}).get("config", {}).get("batch_size")
    steps = max((int(r["step"]) for r in rows if "step" in r), default=0)
    epoch = max((int(r["epoch"]) for r in rows if "epoch" in r), default=0)
    wall, seg_t0, last_t = 0.0, None, None
    for r in rows:
        t = r.get("time")
        if t is None:
            continue
        if r.get("kind") in ("start", "resume"):
            if seg_t0 is not None:
                wall += last_t - seg_t0
            seg_t0 = t
        last_t = t
    if seg_t0 is not None:
        wall += last_t - seg_t0
    trains = [r for r in rows if r.get("kind") == "train"]
    evals = [r for r in rows if r.get("kind") == "eval" and "val/horizon_auc" in r]
    strip = lambda r: {k.removeprefix("val/"): v for k, v in r.items() if k.startswith("val/") or k in ("step", "epoch")}  # noqa: E731
    final = {}
    if trains:
        last = trains[-1]
        final = {k: last[k] for k in ("step", "loss", "loss_zvp", "loss_fovy", "loss_hl", "loss_vline_ce", "loss_hline_ce")
                 if k in last}
    stops = [r for r in rows if r.get("kind") == "stop"]
    return {
        "steps": steps, "epoch": epoch, "batch_size": batch,
        "images_seen": steps * int(batch) if batch else None,
        "wall_s": round(wall, 1),
        "images_per_s": float(np.median([r["images_per_s"] for r in trains])) if trains else None,
        "final_train": final,
        "best_val": strip(max(evals, key=lambda r: r["val/horizon_auc"])) if evals else None,
        "last_val": strip(evals[-1]) if evals else None,
        "evals": len(evals),
        "notes": list(dict.fromkeys(r["message"] for r in rows if r.get("kind") == "note")),  # once each
        "stop": stops[-1].get("reason") if stops else None,
    }

def _sources(cfg: TrainConfig) -> list:
    try:
        return [make_source(parse_source(s), cfg.source_options()) for s in cfg.data]
    except SourceError as err:
        raise TrainError(str(err)) from None


@dataclass
class TrainData:
    """What :func:`build_data` makes: the sources, the mixed dataset, this rank's sampler and
    DataLoader, the per-rank batch and the steps of one epoch."""

    sources: list
    dataset: MixedDataset
    sampler: EpochSampler
    loader: DataLoader
    per_rank: int
    epoch_size: int
    steps_per_epoch: int

    def close(self) -> None:
        """Stop the persistent DataLoader workers now (not at interpreter exit, where a worker
        busy prefetching can be torn down mid-sample)."""
        it = getattr(self.loader, "_iterator", None)
        if it is not None and hasattr(it, "_shutdown_workers"):
            it._shutdown_workers()
        self.loader._iterator = None


def build_data(cfg: TrainConfig, rank: int = 0, world: int = 1) -> TrainData:
    """The training data of rank ``rank`` of ``world``: sources mixed with their weights,
    ``batch_size / world`` images per batch, ``num_workers`` DataLoader workers kept for the
    whole run, forked by :func:`epoch_batches`. Raises :class:`TrainError`."""
    if cfg.batch_size % world:
        raise TrainError(f"batch_size {cfg.batch_size} (global) is not divisible by the {world} ranks")
    per_rank = cfg.batch_size // world
    sources = _sources(cfg)
    epoch_size = cfg.epoch_size or sum(len(s) for s in sources if s.finite)
    if not epoch_size:
        raise TrainError("epoch_size=0 needs a finite source (list:PATH); set epoch_size")
    dataset = MixedDataset(sources, [parse_source(s).weight for s in cfg.data], epoch_size, cfg.dataset_options(), cfg.seed)
    sampler = EpochSampler(epoch_size, rank, world, cfg.seed)
    steps = len(sampler) // per_rank
    if steps < 1:
        raise TrainError(f"epoch_size {epoch_size} is smaller than one global batch ({cfg.batch_size})")
    workers = cfg.num_workers
    loader = DataLoader(dataset, batch_size=per_rank, sampler=sampler, num_workers=workers, collate_fn=collate,
                        drop_last=True, pin_memory=torch.cuda.is_available() and cfg.device != "cpu",
                        worker_init_fn=_worker_init if workers else None, persistent_workers=workers > 0,
                        generator=torch.Generator().manual_seed(cfg.seed))
    return TrainData(sources, dataset, sampler, loader, per_rank, epoch_size, steps)


def train(cfg: TrainConfig, hooks=(), resume: str | os.PathLike | None = None, echo=print) -> TrainResult:
    """Train (or resume) a CTRL-C network as the module docstring says.

    cfg: the run (validated); hooks: objects with ``on_step`` / ``on_eval`` / ``on_checkpoint``;
    resume: a checkpoint of an earlier run (or its folder) to continue from, with ``cfg`` (use
    :func:`load_resume_config` for its saved config); echo: where rank 0's one-line notes go.

    Raises :class:`TrainError` for a config, data or run folder that cannot be used and
    :class:`NonFiniteLossError` when the loss or gradient norm stops being finite.
    """
    validate(cfg)
    ddp = _Dist(cfg.device)
    try:
        with _Stop() as stop:
            return Trainer(cfg, ddp, list(hooks), resume, echo, stop).run()
    finally:
        ddp.close()


class Trainer:
    """One run's state (model, optimizer, data, log); :func:`train` drives it. ``train_step`` is
    also what ``bench/bench_train.py`` times."""

    def __init__(self, cfg: TrainConfig, ddp: _Dist, hooks: list = (), resume=None, echo=None, stop: _Stop | None = None):
        self.cfg, self.ddp, self.hooks, self.stop = cfg, ddp, list(hooks), stop or _Stop()
        self.main = ddp.rank == 0
        self.out = Path(cfg.out)
        self.last = self.out / "last.pth"
        problem = None
        if self.main:  # rank 0 owns the folder; every rank learns its verdict
            if resume is None and self.last.exists():
                problem = f"{self.out} already holds a run (last.pth); resume it (--resume {self.out}) or choose another --out"
            else:
                try:
                    self.out.mkdir(parents=True, exist_ok=True)
                except OSError as err:
                    problem = f"cannot create the run folder {self.out}: {err.strerror or err}"
        problem = ddp.gather(problem)[0]
        if problem:
            raise TrainError(problem)
        self.log = _Log(self.out / "log.jsonl" if self.main else None, echo if self.main else None)
        self.previews = PreviewWriter(self.out) if self.main and cfg.save_previews else None
        if cfg.threads:
            torch.set_num_threads(cfg.threads)
        try:  # fp32 where the device has no bf16 kernels
            self.precision, precision_note = resolve_precision(cfg.precision, ddp.device.type)
        except PrecisionError as err:
            raise TrainError(str(err)) from None

        self.data = build_data(cfg, ddp.rank, ddp.world)
        self.sources, self.dataset, self.sampler, self.loader = (self.data.sources, self.data.dataset, self.data.sampler,
                                                                 self.data.loader)
        self.steps_per_epoch, epoch_size = self.data.steps_per_epoch, self.data.epoch_size
        self.held_out = held_out_panoramas(self.sources)
        try:
            self.val_lists = [RecordSource(parse_source(s).path, cfg.source_options()) for s in cfg.val]
        except SourceError as err:
            raise TrainError(str(err)) from None
        problem = validation_overlap(self.sources, self.val_lists)
        if problem:  # a run must not validate on its own training data
            raise TrainError(problem)

        # Model: the same init on every rank (DDP broadcasts rank 0's anyway); then per-rank RNG.
        torch.manual_seed(cfg.seed)
        weights, note = (None, "backbone: weights from the resumed checkpoint") if resume else resolve_backbone_weights(cfg)
        self.model = build_model(cfg.model_config(), pretrained_backbone=weights).to(ddp.device)
        self.model.train()
        self.net = (DistributedDataParallel(self.model, device_ids=[ddp.device.index] if ddp.device.type == "cuda" else None)
                    if ddp.world > 1 else self.model)
        self.criterion = CTRLCCriterion(weights=cfg.loss_weights(), aux_loss=cfg.aux_loss)
        self.params = [p for p in self.model.parameters() if p.requires_grad]
        self.optimizer = torch.optim.AdamW(param_groups(self.model, cfg), lr=cfg.lr, weight_decay=cfg.weight_decay)
        self.scheduler = torch.optim.lr_scheduler.LambdaLR(
            self.optimizer, LRSchedule(self.steps_per_epoch, cfg.lr_drop, cfg.lr_gamma, cfg.warmup_steps))
        torch.manual_seed(cfg.seed + ddp.rank)
        np.random.seed((cfg.seed + ddp.rank) % 2**32)
        random.seed(cfg.seed + ddp.rank)
        self.epoch, self.step_in_epoch, self.step, self.best, self.metrics = 0, 0, 0, -math.inf, {}
        self.last_val_step = -1  # the step of the last full validation (a resume does not repeat it)
        n_layers = cfg.model_config().dec_layers if cfg.aux_loss else 1
        self.term_names = [f"{t}{'' if i == n_layers - 1 else f'_{i}'}" for i in range(n_layers) for t in TERM_NAMES]
        if resume is not None:
            self._restore(resume_path(resume))
        if self.main:
            self.log.note(note)
            if precision_note:
                self.log.note(precision_note)
            for s, count in zip(self.sources, self.dataset.counts()):
                self.log.note(f"data: {count} per epoch from {s.describe()}")
        self.val = build_val_set(cfg, self.sources, self.val_lists, self.log) if self.main else None
        if self.main:
            self.log.note(f"validation: {len(self.val.samples)} samples" if self.val.samples else "validation: none (val_size=0 or no held-out source)")
            info = dict(config=cfg.to_dict(), held_out=self.held_out, world_size=ddp.world, device=str(ddp.device),
                        precision=self.precision,
                        torch=torch.__version__,
                        steps_per_epoch=self.steps_per_epoch, epoch_size=epoch_size, resumed_from=str(resume) if resume else None)
            (self.out / "config.json").write_text(json.dumps(json_ready(info), indent=2, allow_nan=False) + "\n")
            self.log.write("start", **info, step=self.step, epoch=self.epoch)

    # -- checkpoints ---------------------------------------------------------------------------

    def _restore(self, path: Path) -> None:
        try:
            ckpt = read_checkpoint(path)
        except Exception as err:
            raise TrainError(f"--resume {path}: not a readable checkpoint ({type(err).__name__})") from None
        if "optimizer" not in ckpt:
            raise TrainError(f"--resume {path}: not a training checkpoint (no optimizer state)")
        saved = ckpt.get("train_config") or {}
        for key in ("epoch_size", "batch_size"):  # the position in the data and the schedule depends on them
            if key in saved and saved[key] != getattr(self.cfg, key):
                raise TrainError(f"--resume {path}: {key} {getattr(self.cfg, key)} differs from the run's {saved[key]}; "
                                 "a resumed run keeps it (start a new run to change it)")
        self.model.load_state_dict(ckpt["model"], strict=True)
        self.optimizer.load_state_dict(ckpt["optimizer"])
        for group in self.optimizer.param_groups:  # the saved groups carry the old run's value
            group["weight_decay"] = self.cfg.weight_decay
        # the schedule itself (lr, drops, warm-up) comes from THIS run's config, so that a resume
        # can change it (--lr-drop, --epochs); only the position in it is restored
        sched = {k: v for k, v in ckpt["scheduler"].items() if k != "base_lrs"}
        sched["lr_lambdas"] = [None] * len(self.scheduler.lr_lambdas)
        self.scheduler.load_state_dict(sched)
        for group, base, fn in zip(self.optimizer.param_groups, self.scheduler.base_lrs, self.scheduler.lr_lambdas):
            group["initial_lr"], group["lr"] = base, base * fn(self.scheduler.last_epoch)
        problem = held_out_difference(ckpt.get("held_out"), self.held_out)
        if problem:
            raise TrainError(f"--resume {path}: {problem}")
        self.epoch, self.step_in_epoch, self.step = int(ckpt["epoch"]), int(ckpt["step_in_epoch"]), int(ckpt["step"])
        self.best, self.metrics = float(ckpt.get("best", -math.inf)), dict(ckpt.get("metrics", {}))
        self.last_val_step = int(ckpt.get("last_val_step", -1))
        if ckpt.get("held_out") is None and self.main:
            self.log.note("resume: a run saved before held-out panoramas and data streams were recorded; its crop "
                          "order and traced labels follow today's code, so it will not reach the weights it would have "
                          "reached without the pause")
        states = ckpt.get("rng") or []
        if len(states) == self.ddp.world:
            set_rng_state(states[self.ddp.rank])
        elif self.main:
            self.log.note(f"resume: {len(states)} saved RNG states for {self.ddp.world} ranks; RNG streams restart from the seed")
        # stopped on an epoch's last step (Ctrl-C, max_steps): the run loop ends that epoch first
        # (its validation, best.pth, the epoch checkpoint), as the uninterrupted run did
        if self.main:
            self.log.write("resume", checkpoint=str(path), step=self.step, epoch=self.epoch, step_in_epoch=self.step_in_epoch)

    def _save(self, reason: str) -> Path | None:
        """Write ``last.pth`` (every rank's RNG states gathered); rank 0 returns its path."""
        states = self.ddp.gather(rng_state())
        if not self.main:
            return None
        save_checkpoint(self.model, self.last, train_config=self.cfg.to_dict(), optimizer=self.optimizer.state_dict(),
                        scheduler=self.scheduler.state_dict(), epoch=self.epoch, step_in_epoch=self.step_in_epoch,
                        step=self.step, rng=states, best=self.best, metrics=json_ready(self.metrics),
                        world_size=self.ddp.world, held_out=self.held_out, last_val_step=self.last_val_step)
        self._announce(self.last, reason)
        return self.last

    def _announce(self, path: Path, reason: str) -> None:
        self.log.write("checkpoint", path=str(path), reason=reason, step=self.step, epoch=self.epoch)
        _call(self.hooks, "on_checkpoint", CheckpointInfo(path, reason, self.step, self.epoch, dict(self.metrics)))

    # -- validation ----------------------------------------------------------------------------

    def _validate(self, full: bool) -> None:
        """Rank 0 validates (all samples or the previews); the other ranks wait."""
        if self.main and self.val.samples:
            limit = None if full else max(1, self.cfg.preview_samples)
            metrics, per_sample = validate_model(self.model, self.val, self.cfg, self.ddp.device, self.criterion, limit,
                                                 precision=self.precision)
            if full:
                self.metrics, self.last_val_step = metrics, self.step
                self.log.write("eval", step=self.step, epoch=self.epoch, **{f"val/{k}": v for k, v in metrics.items()})
                self._echo_eval()
                if self.step > 0 and np.isfinite(metrics.get("horizon_auc", np.nan)) and metrics["horizon_auc"] > self.best:
                    self.best = metrics["horizon_auc"]
                    best = self.out / "best.pth"
                    save_checkpoint(self.model, best, train_config=self.cfg.to_dict(), step=self.step, epoch=self.epoch,
                                    metrics=json_ready(metrics), held_out=self.held_out)
                    self._announce(best, "best")
            info = EvalInfo(self.step, self.epoch, full, metrics, previews(self.val, per_sample, self.cfg.preview_samples))
            if self.previews is not None:
                self.previews.write(info)
            _call(self.hooks, "on_eval", info)
        self.ddp.barrier()

    def _echo_eval(self) -> None:
        m = self.metrics
        if self.log.echo is not None and "horizon_auc" in m:
            self.log.echo(f"epoch {self.epoch} step {self.step}: val horizon AUC {m['horizon_auc'] * 100:.1f}%, "
                          f"up {m['up_error_deg_median']:.2f} deg, FoV {m['fov_error_deg_median']:.2f} deg (medians), "
                          f"loss {m['loss']:.3f}")

    # -- the loop ------------------------------------------------------------------------------

    def _stats(self, total: torch.Tensor, terms: dict, flags: list[float]) -> torch.Tensor:
        """[total, each term, each term's presence, flags...] averaged over ranks (one all_reduce)."""
        vals = [total.detach().float()] + [terms[k].detach().float() if k in terms else total.new_zeros((), dtype=torch.float32)
                                           for k in self.term_names]
        vec = torch.stack(vals + [total.new_tensor(float(k in terms), dtype=torch.float32) for k in self.term_names]
                          + [total.new_tensor(f, dtype=torch.float32) for f in flags])
        return self.ddp.all_reduce_mean(vec).cpu()

    def train_step(self, batch: dict, flags=()) -> torch.Tensor:
        """One optimizer step on this rank's share of a batch (collated) -> the step's stats,
        averaged over ranks: [total, each of ``term_names``, their presence, non-finite, *flags]
        (flags: this rank's stop requests; any rank's request shows as > 0). A non-finite loss or
        gradient norm raises :class:`NonFiniteLossError` before the weights change."""
        cfg = self.cfg
        batch = _to_device(batch, self.ddp.device)
        out = _forward(self.net, batch, self.precision, self.ddp.device)
        total, terms = self.criterion(out, batch)
        total = total + 0.0 * sum(v.float().sum() for v in out.layers.values())  # every head in the graph (DDP)
        stats = self._stats(total, terms, [float(not torch.isfinite(total)), *flags])
        if stats[-1 - len(flags)] > 0:
            local = total.detach().float().item()
            self._non_finite("loss", batch, local if not math.isfinite(local) else float("nan"))
        self.optimizer.zero_grad(set_to_none=True)
        total.backward()
        norm = (torch.nn.utils.clip_grad_norm_(self.params, cfg.clip_max_norm) if cfg.clip_max_norm > 0
                else torch.nn.utils.get_total_norm([p.grad for p in self.params if p.grad is not None]))
        if not torch.isfinite(norm):
            self._non_finite("gradient norm", batch, float(norm))
        self.optimizer.step()
        self.lrs_used = {g["name"]: g["lr"] for g in self.optimizer.param_groups}  # what the log reports
        self.scheduler.step()
        self.step += 1
        self.step_in_epoch += 1
        return stats

    def _non_finite(self, what: str, batch: dict, value: float) -> None:
        ids = [i for rank_ids in self.ddp.gather(list(batch["sample_id"])) for i in rank_ids]
        ckpt = str(self.last) if self.last.exists() else None
        message = (f"non-finite {what} ({value}) at step {self.step + 1} (epoch {self.epoch}); the weights were not updated; "
                   f"batch samples: {', '.join(ids)}; last good checkpoint: {ckpt or 'none written yet'}")
        if self.main:
            self.log.write("stop", reason=f"non-finite {what}", step=self.step + 1, epoch=self.epoch, sample_ids=ids, checkpoint=ckpt)
        raise NonFiniteLossError(message, self.step + 1, ids, ckpt)

    def run(self) -> TrainResult:
        cfg, ddp = self.cfg, self.ddp
        t_start = time.monotonic()
        status = "done"
        window = {"stats": [], "images": 0, "wait": 0.0, "t": time.perf_counter()}
        try:
            if self.step == 0:
                self._validate(full=True)  # the untrained network: where the curves start
            if self.step_in_epoch >= self.steps_per_epoch:  # resumed where an epoch had just ended
                self._end_epoch()
            while self.epoch < cfg.epochs and status == "done":
                self.sampler.set_epoch(self.epoch, skip=self.step_in_epoch * self.data.per_rank)
                bar = _bar(cfg, self.main, self.steps_per_epoch, self.step_in_epoch, self.epoch)
                t_wait = time.perf_counter()
                for batch in epoch_batches(self.loader):
                    window["wait"] += time.perf_counter() - t_wait
                    timeout = cfg.max_minutes > 0 and time.monotonic() - t_start > cfg.max_minutes * 60
                    stats = self.train_step(batch, (float(bool(self.stop.requested)), float(timeout)))
                    window["stats"].append(stats)
                    window["images"] += cfg.batch_size
                    if self.main:
                        bar.update(1)
                    if self.step % cfg.log_every == 0 or self.step_in_epoch == self.steps_per_epoch:
                        self._log_window(window, bar)
                    if stats[-2] > 0:
                        status = "interrupted"
                    elif stats[-1] > 0:
                        status = "time_limit"
                    elif cfg.max_steps and self.step >= cfg.max_steps:
                        status = "max_steps"
                    if status != "done":
                        break
                    if cfg.preview_every and self.step % cfg.preview_every == 0:
                        self._validate(full=False)
                    if cfg.checkpoint_every and self.step % cfg.checkpoint_every == 0 and self.step_in_epoch < self.steps_per_epoch:
                        self._save("periodic")
                    t_wait = time.perf_counter()
                if bar is not None:
                    bar.close()
                if status != "done":
                    break
                self._end_epoch()
            if status != "done":
                if window["stats"]:
                    self._log_window(window, None)
                if status != "interrupted":  # Ctrl-C: save and go, no validation pass
                    self._validate(full=True)
                self._save("interrupted" if status == "interrupted" else "final")
                if self.main:
                    self.log.write("stop", reason=status, step=self.step, epoch=self.epoch)
            elif self.main:
                self.log.write("stop", reason="done", step=self.step, epoch=self.epoch)
        finally:
            self.data.close()
            self.log.close()
        return TrainResult(status, self.step, self.epoch, self.out, self.last if self.main else None, dict(self.metrics))

    def _end_epoch(self) -> None:
        """The next epoch starts: validation where due (and best.pth), the epoch checkpoint."""
        self.epoch, self.step_in_epoch = self.epoch + 1, 0
        due = self.epoch % self.cfg.val_every == 0 or self.epoch == self.cfg.epochs
        if due and self.last_val_step != self.step:  # a stop at this step (max_steps) validated already
            self._validate(full=True)
        self._save("epoch")

    def _log_window(self, window: dict, bar) -> None:
        stats = torch.stack(window["stats"]).mean(0)
        n = len(self.term_names)
        terms = {k: float(stats[1 + i] / stats[1 + n + i]) for i, k in enumerate(self.term_names) if stats[1 + n + i] > 0}
        elapsed = time.perf_counter() - window["t"]
        lrs = dict(self.lrs_used)
        info = StepInfo(self.step, self.epoch, self.step_in_epoch, self.steps_per_epoch, float(stats[0]), terms, lrs,
                        window["images"] / max(elapsed, 1e-9), window["wait"] / max(elapsed, 1e-9), self.ddp.world)
        window.update(stats=[], images=0, wait=0.0, t=time.perf_counter())
        if not self.main:
            return
        self.log.write("train", step=info.step, epoch=info.epoch, step_in_epoch=info.step_in_epoch, loss=info.loss,
                       **terms, **lrs, images_per_s=info.images_per_s, data_wait=info.data_wait)
        if bar is not None:
            bar.set_postfix(loss=f"{info.loss:.3f}", lr=f"{lrs['lr']:.2e}", refresh=False)
        _call(self.hooks, "on_step", info)


def _bar(cfg: TrainConfig, main: bool, total: int, initial: int, epoch: int):
    if not main:
        return None
    from tqdm import tqdm

    return tqdm(total=total, initial=initial, desc=f"epoch {epoch + 1}/{cfg.epochs}", unit="step",
                disable=not cfg.progress, dynamic_ncols=True, leave=False)


__all__ = [
    "CheckpointInfo", "EvalInfo", "NonFiniteLossError", "RECIPES", "SamplePreview", "StepInfo", "TrainConfig",
    "TrainError", "TrainResult", "apply_overrides", "config_from_dict", "load_resume_config", "resolve_backbone_weights",
    "run_files", "summarize_log", "train", "train_command", "validate",
]
