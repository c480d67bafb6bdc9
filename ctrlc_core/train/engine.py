"""The training engine: ONE loop for one CPU, one GPU or N GPUs / nodes (``torchrun`` + DDP).

The loop is DETR's (and the official CTRL-C ``main.py``): AdamW with a backbone and a rest
parameter group, StepLR drops with a linear warm-up, gradient clipping,
:class:`~ctrlc_core.losses.CTRLCCriterion` on every decoder layer. :func:`train` validates the
config and drives a :class:`Trainer`: the data (``loader.py``), validation at epoch ends and
previews every ``preview_every`` steps (``validation.py``), atomic resumable checkpoints (the
optimizer, scheduler, every rank's RNG states, epoch and step, so a resume reaches the same
weights), the log (``run_folder.RunLog``), the hooks (``events.py``). SIGINT / SIGTERM finish the
current step, save and return; a second SIGINT aborts. A non-finite loss or gradient norm stops
before the weights change (:class:`NonFiniteLossError`). See the package docstring for the rest.
"""

from __future__ import annotations

import json
import math
import os
import random
import re
import signal
import time
from pathlib import Path

import numpy as np
import torch
from torch.nn.parallel import DistributedDataParallel

from ..data.sources import RecordSource, SourceError, parse_source
from ..data.splits import held_out_difference, held_out_panoramas, validation_overlap
from ..jsonable import json_ready
from ..losses import CTRLCCriterion
from ..model import CTRLC, build_model
from ..model.backbone import estimate_norm_statistics, norms_are_identity, thaw_norms, train_stem_convolutions
from ..model.checkpoint import save_checkpoint
from ..model.official import read_checkpoint
from ..precision import PrecisionError, resolve_precision
from ..report import validation_line
from .config import TrainConfig, TrainError, validate
from .distributed import Distributed
from .events import CheckpointInfo, EvalInfo, StepInfo, TrainResult
from .loader import build_data, epoch_batches
from .previews import PreviewWriter
from .run_folder import RunLog, resume_path
from .validation import TERM_NAMES, build_val_set, forward, sample_previews, to_device, validate_model


class NonFiniteLossError(RuntimeError):
    """Training stopped at a non-finite loss or gradient norm. ``step``, ``sample_ids`` (every
    rank's batch), ``checkpoint``: the last good checkpoint (None if none was written yet)."""

    def __init__(self, message: str, step: int, sample_ids: list[str], checkpoint: str | None):
        super().__init__(message)
        self.step, self.sample_ids, self.checkpoint = step, sample_ids, checkpoint



def standard_backbone_file(backbone: str) -> str:
    """File name torchvision caches the ImageNet weights of ``backbone`` under (its V1 weights,
    the ones DETR and CTRL-C start from), read from torchvision's weight enum (no download)."""
    import torchvision

    enum = getattr(torchvision.models, f"ResNet{backbone.removeprefix('resnet')}_Weights")
    return enum.IMAGENET1K_V1.url.rsplit("/", 1)[-1]


_LAYER_KEY = re.compile(r"^(transformer\.(encoder|decoder)\.layers\.)(\d+)(\..*)$")


def _depth_hint(path: str, config) -> str:
    """'; init_layers=map ...' when the checkpoint at ``path`` is ``config`` but for its encoder /
    decoder depth, else ''."""
    from ..model.checkpoint import CheckpointLoadError, load_model

    try:
        other = load_model(path)[0].config
    except CheckpointLoadError:
        return ""
    same = other.replace(enc_layers=config.enc_layers, dec_layers=config.dec_layers, input_size=config.input_size,
                         max_lines=config.max_lines) == config
    return "; init_layers=map allows another encoder / decoder depth" if same else ""


def init_from(model, path: str, layers: str = "strict") -> str | None:
    """Copy a checkpoint's network weights (ours or official, ``load_model``) into ``model``.

    ``layers="strict"``: the same architecture, every tensor. ``"map"``: the encoder and decoder
    may have another depth than the checkpoint's: layer i takes the checkpoint's layer i, a deeper
    stack repeats its last layer (how DETR-style stacks are grown), a shallower one keeps its first
    layers (each decoder layer was trained to answer by the loss on every layer); every other
    tensor must match. ``"partial"``: as ``"map"``, but a tensor the checkpoint lacks or holds in
    another shape keeps its fresh init (e.g. ``input_proj`` after ``model.backbone_layers=3``).
    TrainError (one line) when the file is unusable or another architecture (``partial``: nothing
    in common). Returns a note saying how layers were mapped and what kept its init, else None.
    """
    from ..model.checkpoint import CheckpointLoadError, load_model

    try:
        source, _ = load_model(path, model.config if layers == "strict" else None)
    except CheckpointLoadError as err:
        if layers == "strict":
            raise TrainError(f"`init_weights`: {err}{_depth_hint(path, model.config)}") from None
        try:  # a bare official state dict names no architecture (load_model assumes paper): try this run's
            source, _ = load_model(path, model.config)
        except CheckpointLoadError:
            raise TrainError(f"`init_weights`: {err}") from None
    state = source.state_dict()
    depth = {"encoder": source.config.enc_layers, "decoder": source.config.dec_layers}
    mine = model.state_dict()
    taken = {}
    for k in mine:
        m = _LAYER_KEY.match(k) if layers != "strict" else None
        taken[k] = k if m is None or not depth[m[2]] else f"{m[1]}{min(int(m[3]), depth[m[2]] - 1)}{m[4]}"
    wrong = [k for k in mine if taken[k] not in state or state[taken[k]].shape != mine[k].shape]
    if wrong and (layers != "partial" or len(wrong) == len(mine)):
        hint = "" if layers != "strict" else "; init_layers=map allows another encoder / decoder depth"
        raise TrainError(f"`init_weights={path}`: another architecture ({len(wrong)} tensors differ, e.g. {wrong[0]}){hint}")
    model.load_state_dict({k: state[taken[k]].to(mine[k].dtype) if k not in wrong else mine[k] for k in mine}, strict=True)
    mapped = [(part, depth[part], n) for part, n in (("encoder", model.config.enc_layers), ("decoder", model.config.dec_layers))
              if n != depth[part]]
    kept = [f"{len(wrong)} tensors keep their fresh init ({', '.join(wrong[:3])}{', ...' if len(wrong) > 3 else ''})"] if wrong else []
    if not mapped and not kept:
        return None
    def how(d: int, n: int) -> str:
        if n < d:
            return f"its first {n}"
        return (f"layer {d} repeats" if n == d + 1 else f"layers {d}-{n - 1} repeat") + f" its layer {d - 1}"

    return "; ".join([f"{part} {n} layers from the checkpoint's {d} ({how(d, n)})" for part, d, n in mapped] + kept)


NORM_SAMPLES = 16  # training images whose activations set the frozen norms' statistics


def estimate_backbone_norms(model: CTRLC, dataset, mode: str) -> str | None:
    """``norm_stats``: "estimate" (always) or "auto" (only when every frozen norm of the backbone
    is the identity: a random init, or a checkpoint trained from one, where the ResNet has no
    normalization and training can grow its features without bound: ~1e5 in the demo network,
    where the gradient through them is not finite) sets the
    backbone's frozen-norm statistics from the first :data:`NORM_SAMPLES` training images of epoch
    0 (the same on every rank); "keep" never. -> the log's note, or None."""
    backbone = model.backbone[0]
    if mode == "keep" or (mode == "auto" and not norms_are_identity(backbone)):
        return None
    n = min(NORM_SAMPLES, len(dataset))
    count = estimate_norm_statistics(backbone, torch.stack([dataset[(0, i)]["image"] for i in range(n)]))
    why = "asked for" if mode == "estimate" else "its frozen norms were the identity"
    return f"backbone: the statistics of its {count} frozen norms estimated from {n} training images ({why})"


def trainable_backbone(model: CTRLC, cfg: TrainConfig) -> list[str]:
    """``train_stem`` and ``backbone_norm="batch"`` applied to the backbone (before the optimizer
    is built; on a resume too, whose state dict then has the trained norms' keys) -> the log's notes."""
    backbone, notes = model.backbone[0], []
    if cfg.train_stem:
        train_stem_convolutions(backbone)
        notes.append("backbone: conv1 and layer1 train too")
    if cfg.backbone_norm == "batch":
        notes.append(f"backbone: its {thaw_norms(backbone)} norms train (batch statistics)")
    return notes


def resolve_backbone_weights(cfg: TrainConfig) -> tuple[str | None, str]:
    """(path or None, one-line note): ``backbone_weights``, else torchvision's cache
    (``torch.hub.get_dir()/checkpoints/<standard file>``) if the file is already there, else
    random init. Never downloads."""
    backbone = cfg.model_config().backbone
    if cfg.backbone_weights:
        p = Path(cfg.backbone_weights)
        if not p.is_file():
            raise TrainError(f"`backbone_weights={p}`: file not found")
        return str(p), f"backbone {backbone}: ImageNet weights from {p}"
    cached = Path(torch.hub.get_dir()) / "checkpoints" / standard_backbone_file(backbone)
    if cached.is_file():
        return str(cached), f"backbone {backbone}: ImageNet weights from torchvision's cache {cached}"
    return None, (f"backbone {backbone}: random init (no `backbone_weights`, and no {cached.name} in "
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



class StopRequest:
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



def call_hooks(hooks, name: str, payload) -> None:
    """``hook.<name>(payload)`` for every hook that has the method."""
    for h in hooks:
        fn = getattr(h, name, None)
        if fn is not None:
            fn(payload)



def train(cfg: TrainConfig, hooks=(), resume: str | os.PathLike | None = None, echo=print) -> TrainResult:
    """Train (or resume) a CTRL-C network as the module docstring says.

    cfg: the run (validated); hooks: objects with ``on_step`` / ``on_eval`` / ``on_checkpoint``;
    resume: a checkpoint of an earlier run (or its folder) to continue from, with ``cfg`` (use
    :func:`load_resume_config` for its saved config); echo: where rank 0's one-line notes go.

    Raises :class:`TrainError` for a config, data or run folder that cannot be used and
    :class:`NonFiniteLossError` when the loss or gradient norm stops being finite.
    """
    validate(cfg)
    ddp = Distributed(cfg.device)
    try:
        with StopRequest() as stop:
            return Trainer(cfg, ddp, list(hooks), resume, echo, stop).run()
    finally:
        ddp.close()



class Trainer:
    """One run's state (model, optimizer, data, log); :func:`train` drives it. ``train_step`` is
    also what ``bench/bench_train.py`` times."""

    def __init__(self, cfg: TrainConfig, ddp: Distributed, hooks: list = (), resume=None, echo=None, stop: StopRequest | None = None):
        self.cfg, self.ddp, self.hooks, self.stop = cfg, ddp, list(hooks), stop or StopRequest()
        self.main = ddp.rank == 0
        self.out = Path(cfg.out)
        self.last = self.out / "last.pth"
        problem = None
        if self.main:  # rank 0 owns the folder; every rank learns its verdict
            if resume is None and self.last.exists():
                problem = f"{self.out} already holds a run (last.pth); resume it (`resume={self.out}`) or choose another `out`"
            else:
                try:
                    self.out.mkdir(parents=True, exist_ok=True)
                except OSError as err:
                    problem = f"cannot create the run folder {self.out}: {err.strerror or err}"
        problem = ddp.gather(problem)[0]
        if problem:
            raise TrainError(problem)
        self.log = RunLog(self.out / "log.jsonl" if self.main else None, echo if self.main else None)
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
        if resume:
            weights, note = None, "backbone: weights from the resumed checkpoint"
        elif cfg.init_weights:
            weights, note = None, f"init: every weight from `init_weights={cfg.init_weights}` (a fine-tune)"
        else:
            weights, note = resolve_backbone_weights(cfg)
        self.model = build_model(cfg.model_config(), pretrained_backbone=weights)
        if cfg.init_weights and not resume:
            mapped = init_from(self.model, cfg.init_weights, cfg.init_layers)
            if mapped:
                note += f"; {mapped}"
        if not resume:
            norms = estimate_backbone_norms(self.model, self.dataset, cfg.norm_stats)
            if norms:
                note += f"; {norms}"
        note += "".join(f"; {n}" for n in trainable_backbone(self.model, cfg))
        self.model = self.model.to(ddp.device)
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
            raise TrainError(f"`resume={path}`: not a readable checkpoint ({type(err).__name__})") from None
        if "optimizer" not in ckpt:
            raise TrainError(f"`resume={path}`: not a training checkpoint (no optimizer state)")
        saved = ckpt.get("train_config") or {}
        for key in ("epoch_size", "batch_size", "backbone_norm", "train_stem"):  # the data's position and the schedule, or the optimizer's parameters
            before = saved.get(key, getattr(TrainConfig, key))  # older runs saved no key: the default
            if saved and before != getattr(self.cfg, key):
                raise TrainError(f"`resume={path}`: {key} {getattr(self.cfg, key)} differs from the run's {before}; "
                                 "a resumed run keeps it (start a new run to change it)")
        self.model.load_state_dict(ckpt["model"], strict=True)
        self.optimizer.load_state_dict(ckpt["optimizer"])
        for group in self.optimizer.param_groups:  # the saved groups carry the old run's value
            group["weight_decay"] = self.cfg.weight_decay
        # the schedule itself (lr, drops, warm-up) comes from THIS run's config, so that a resume
        # can change it (lr_drop, epochs); only the position in it is restored
        sched = {k: v for k, v in ckpt["scheduler"].items() if k != "base_lrs"}
        sched["lr_lambdas"] = [None] * len(self.scheduler.lr_lambdas)
        self.scheduler.load_state_dict(sched)
        for group, base, fn in zip(self.optimizer.param_groups, self.scheduler.base_lrs, self.scheduler.lr_lambdas):
            group["initial_lr"], group["lr"] = base, base * fn(self.scheduler.last_epoch)
        problem = held_out_difference(ckpt.get("held_out"), self.held_out)
        if problem:
            raise TrainError(f"`resume={path}`: {problem}")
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
        call_hooks(self.hooks, "on_checkpoint", CheckpointInfo(path, reason, self.step, self.epoch, dict(self.metrics)))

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
            info = EvalInfo(self.step, self.epoch, full, metrics, sample_previews(self.val, per_sample, self.cfg.preview_samples))
            if self.previews is not None:
                self.previews.write(info)
            call_hooks(self.hooks, "on_eval", info)
        self.ddp.barrier()

    def _echo_eval(self) -> None:
        m = self.metrics
        if self.log.echo is not None and "horizon_auc" in m:
            self.log.echo(f"epoch {self.epoch} step {self.step}: val {validation_line(m)}")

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
        batch = to_device(batch, self.ddp.device)
        out = forward(self.net, batch, self.precision, self.ddp.device)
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
        cfg = self.cfg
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
        call_hooks(self.hooks, "on_step", info)



def _bar(cfg: TrainConfig, main: bool, total: int, initial: int, epoch: int):
    if not main:
        return None
    from tqdm import tqdm

    return tqdm(total=total, initial=initial, desc=f"epoch {epoch + 1}/{cfg.epochs}", unit="step",
                disable=not cfg.progress, dynamic_ncols=True, leave=False)


__all__ = ["LRSchedule", "NORM_SAMPLES", "NonFiniteLossError", "estimate_backbone_norms", "StopRequest", "Trainer", "param_groups", "resolve_backbone_weights",
           "rng_state", "set_rng_state", "standard_backbone_file", "train"]
