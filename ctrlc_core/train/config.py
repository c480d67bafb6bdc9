"""What a training run depends on: :class:`TrainConfig`, the recipes (:data:`RECIPES`),
``KEY=VALUE`` overrides (:func:`apply_overrides`), saved configs read back
(:func:`config_from_dict`) and the command line that gives a config (:func:`train_command`, for
model cards). Plain Python: ``ctrlc train --help`` builds its flags from these fields without
importing torch; the engine is ``engine.py``.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

from ..jsonable import json_ready
from ..model.configs import ModelConfig, get_config

PRECISIONS = ("fp32", "bf16")
# Network fields that are the run's data settings: one value drives both (TrainConfig.model_config).
DATA_DRIVEN_MODEL_FIELDS = {"input_size": "input_size", "max_lines": "num_lines"}


class TrainError(ValueError):
    """A training request that cannot run (bad config, data, run folder); one line."""




@dataclass(frozen=True)
class TrainConfig:
    """Everything a run depends on. Sizes in pixels (W, H); ``batch_size`` and ``epoch_size``
    count images over ALL ranks; steps are optimizer steps.

    model / model_overrides: a ``ModelConfig`` preset and field changes (``model.dropout=0``).
    backbone_weights: a local torchvision ResNet state dict; None: torchvision's cache if the
        standard file is there, else random init (the log says which). Nothing downloads.
    init_weights: a checkpoint (ours or official) whose network weights the run starts from, a
        fine-tune: its optimizer, schedule and step are not taken (``--resume`` continues a run);
        the architecture must be this run's; init_layers "map" lets the encoder and decoder
        depth differ (``engine.init_from``), "partial" also leaves tensors of another shape at
        their init, "strict" allows neither. norm_stats: the backbone's frozen batch-norm
        statistics at the start of a run (not a resume): "auto" estimates them from training
        images when they are all the identity (a random-init backbone, or a checkpoint trained
        from one: no normalization, features grown to ~1e5 in the demo network), "estimate" always, "keep" never
        (``engine.estimate_backbone_norms``; not in the paper, whose backbone is ImageNet's).
        backbone_norm: "frozen" (official: the norms' statistics never change) or "batch" (they
        are trained ``nn.BatchNorm2d`` layers: each training batch is normalized, the running
        statistics follow, ``model.backbone.thaw_norms``; with several ranks each normalizes its
        own share of the batch; the checkpoint loads into the frozen inference network as it is).
        train_stem: also train conv1 and layer1, which the official code freezes (right after
        ImageNet; after a random init they would stay random).
    data: source specs (``data.sources.parse_source``); val: extra validation sources (lists);
        held-out panoramas and reserved synthetic scenes of ``data`` validate too, ``val_size``
        samples per source (0: no validation).
    epoch_size: samples per epoch; 0 = the total size of the finite sources (an error if all
        sources are infinite). input_size, num_lines: network input (``DatasetOptions``).
    synthetic_size, crop_sizes, protocol, val_fraction, split: how sources make images and hold
        panoramas out (``SourceOptions``; split "hash" by (seed, file name), "shuffle" the older
        split that runs saved without this field keep). augment, augment_p: photometric and lens
        augmentation of the training images (``data.augment``; "none", "all", or a list), each
        op with probability augment_p. line_dropout: the probability that a training sample's
        line tokens are all masked (it is left out of the line losses), so the network must answer
        it from the image alone (not in the paper; 0: off, as official).
    lr, lr_backbone, weight_decay: AdamW; lr_drop: epochs at which the lr is multiplied by
        lr_gamma (StepLR / MultiStepLR); warmup_steps: linear warm-up; clip_max_norm: gradient
        clipping (0: none). loss_*: loss weights (``losses.LossWeights``); aux_loss: on every layer.
    precision: fp32 or bf16 (autocast); device: auto, cpu or cuda; threads: torch threads of the
        training process (0: torch's default); num_workers: DataLoader worker processes.
    out: run folder; log_every, checkpoint_every (0: epoch ends only), preview_every (0: never;
        ``on_eval`` with the preview samples only) in steps; val_every in epochs;
        preview_samples: how many validation samples hooks see (at most 8); save_previews: write
        them at every evaluation to ``<out>/previews/`` (``previews.py``: what ``--replay``
        shows); max_steps,
        max_minutes: stop early (and save) after this many steps / minutes (0: no limit);
        progress: the tqdm bar.
    """

    model: str = "paper"
    model_overrides: dict = field(default_factory=dict)
    backbone_weights: str | None = None
    init_weights: str | None = None
    init_layers: str = "strict"
    norm_stats: str = "auto"
    backbone_norm: str = "frozen"
    train_stem: bool = False
    data: tuple[str, ...] = ("synthetic:1",)
    val: tuple[str, ...] = ()
    val_size: int = 48
    epoch_size: int = 10_000
    input_size: tuple[int, int] = (512, 512)
    num_lines: int = 512
    synthetic_size: tuple[int, int] = (640, 480)
    crop_sizes: tuple[tuple[int, int], ...] = ((640, 640), (640, 480))
    protocol: str = "gsv"
    val_fraction: float = 0.15
    split: str = "hash"
    augment: str = "none"
    augment_p: float = 0.5
    line_dropout: float = 0.0
    batch_size: int = 48
    epochs: int = 30
    lr: float = 1e-4
    lr_backbone: float = 1e-4
    weight_decay: float = 1e-4
    lr_drop: tuple[int, ...] = (20,)
    lr_gamma: float = 0.1
    warmup_steps: int = 0
    clip_max_norm: float = 0.1
    # losses.LossWeights' defaults (official ctrl-c.yaml: 1 for all five, no consistency); a test keeps them equal
    loss_zvp: float = 1.0
    loss_fovy: float = 1.0
    loss_hl: float = 1.0
    loss_vline: float = 1.0
    loss_hline: float = 1.0
    loss_consistency: float = 0.0
    aux_loss: bool = True
    precision: str = "fp32"
    device: str = "auto"
    threads: int = 0
    num_workers: int = 4
    seed: int = 0
    out: str = "out/train/run"
    log_every: int = 20
    checkpoint_every: int = 500
    val_every: int = 1
    preview_every: int = 0
    preview_samples: int = 8
    save_previews: bool = True
    max_steps: int = 0
    max_minutes: float = 0.0
    progress: bool = True

    def model_config(self) -> ModelConfig:
        """The network: the preset, with the input size and line slots of this run (so inference
        on the checkpoint prepares images the same way), then ``model_overrides`` (which may not
        set those two: :data:`DATA_DRIVEN_MODEL_FIELDS`)."""
        return get_config(self.model, **{"input_size": tuple(self.input_size), "max_lines": self.num_lines,
                                         **self.model_overrides})

    def loss_weights(self):
        """-> ``losses.LossWeights`` (imports torch)."""
        from ..losses import LossWeights

        return LossWeights(self.loss_zvp, self.loss_fovy, self.loss_hl, self.loss_vline, self.loss_hline, self.loss_consistency)

    def dataset_options(self):
        """-> ``data.dataset.DatasetOptions`` (imports torch)."""
        from ..data.dataset import DatasetOptions

        return DatasetOptions(input_size=tuple(self.input_size), num_lines=self.num_lines, on_error="raise")

    def augmentation(self):
        """-> ``data.augment.Augmentation`` of ``augment`` / ``augment_p`` (ValueError if unknown)."""
        from ..data.augment import Augmentation

        return Augmentation.parse(self.augment, self.augment_p)

    def source_options(self):
        """-> ``data.sources.SourceOptions`` (imports torch)."""
        from ..data.sources import SourceOptions

        return SourceOptions(tuple(self.synthetic_size), tuple(tuple(s) for s in self.crop_sizes), self.protocol,
                             self.val_fraction, self.seed, self.split)

    def to_dict(self) -> dict:
        return json_ready(dataclasses.asdict(self))


# One line per field: what ``ctrlc train --help`` shows (sizes W x H in pixels; steps are optimizer steps).
FIELD_HELP = {
    "model": "network preset: paper, cpu-small or official-tiny",
    "model_overrides": "network field changes (model.FIELD=VALUE)",
    "backbone_weights": "a local torchvision ResNet state dict; none: torchvision's cache if the file is there, else random init",
    "init_weights": "start from this checkpoint's network weights (a fine-tune: fresh optimizer and schedule); none: from the backbone's init",
    "init_layers": "strict: init_weights must be this architecture; map: another encoder / decoder depth (layers by index, the last repeated); partial: map, and tensors of another shape keep their init",
    "norm_stats": "the backbone's frozen batch-norm statistics at the start: auto (estimated from training images when they are the identity, as after a random init), estimate, keep",
    "backbone_norm": "the backbone's batch norms while training: frozen (official) or batch (trained, batch statistics; for a random-init backbone)",
    "train_stem": "also train conv1 and layer1 (frozen in the official code, which starts from ImageNet)",
    "data": "training sources with weights: synthetic[:W], panos:DIR[:W], list:PATH[:W]",
    "val": "extra validation lists (list:PATH)",
    "val_size": "validation samples per source (0: no validation)",
    "epoch_size": "images per epoch over all ranks (0: the size of the finite sources)",
    "input_size": "network input WxH; the checkpoint runs at it",
    "num_lines": "line slots per image; the checkpoint runs with them",
    "synthetic_size": "size WxH of the rendered synthetic scenes",
    "crop_sizes": "panorama crop sizes WxH,WxH (one drawn per crop)",
    "augment": "training-image augmentation: none, all, or a comma list of distortion, resolution, blur, color, vignette, noise, jpeg",
    "augment_p": "probability of each augmentation op per image",
    "line_dropout": "probability that a training sample is shown no line token and answered from the image alone (0: off, as official)",
    "protocol": "camera ranges of the panorama crops: gsv or sun360",
    "val_fraction": "share of the panoramas held out for validation",
    "split": "how panoramas are held out: hash (by seed and file name) or shuffle (runs before the hash split)",
    "batch_size": "images per optimizer step over all ranks",
    "epochs": "epochs to train",
    "lr": "AdamW learning rate of the transformer and heads",
    "lr_backbone": "AdamW learning rate of the backbone",
    "weight_decay": "AdamW weight decay",
    "lr_drop": "epochs at which the learning rates are multiplied by lr_gamma (comma-separated)",
    "lr_gamma": "the factor at each lr_drop",
    "warmup_steps": "linear learning-rate warm-up steps",
    "clip_max_norm": "gradient clipping norm (0: none)",
    "loss_zvp": "weight of the zenith VP loss l_z",
    "loss_fovy": "weight of the FoV loss l_f",
    "loss_hl": "weight of the horizon loss l_h",
    "loss_vline": "weight of the vertical line-classification loss l_zc",
    "loss_hline": "weight of the horizontal line-classification loss l_hc",
    "loss_consistency": "weight of the zenith / horizon consistency term (not in the paper; 0: off)",
    "aux_loss": "the losses on every decoder layer (true / false)",
    "precision": "fp32 or bf16 (autocast; fp32 where the device has no bf16 kernels, and the log says so)",
    "device": "auto, cpu or cuda",
    "threads": "torch threads of the training process (0: torch's default)",
    "num_workers": "DataLoader worker processes",
    "seed": "seed of the data, the split and the initialisation",
    "out": "run folder",
    "log_every": "steps between log lines",
    "checkpoint_every": "steps between periodic checkpoints (0: at epoch ends only)",
    "val_every": "epochs between validation passes",
    "preview_every": "steps between the views' preview evaluations (0: never)",
    "preview_samples": "validation samples the views and previews show (at most 8)",
    "save_previews": "store every evaluation's previews in OUT/previews, for replaying the run in the views (true / false)",
    "max_steps": "stop (and save) after this many steps (0: no limit)",
    "max_minutes": "stop (and save) after this many minutes (0: no limit)",
    "progress": "show the progress bar (true / false)",
}


RECIPES = {
    # The official recipe (jwlee-vcl/CTRL-C ctrl-c.yaml): AdamW 1e-4 / 1e-4, wd 1e-4, batch 48,
    # 30 epochs, lr x0.1 at 20, clip 0.1, all five losses on every decoder layer, paper model.
    "paper": TrainConfig(),
    # Learns in tens of minutes on a 2-core CPU (measured: docs/BENCHMARKS.md, "Training").
    "cpu-small": TrainConfig(
        model="cpu-small", input_size=(256, 256), num_lines=256, synthetic_size=(640, 480), batch_size=8,
        epoch_size=800, epochs=20, lr=3e-4, lr_backbone=3e-4, lr_drop=(16,), warmup_steps=100, val_size=24,
        threads=1, num_workers=2, log_every=10, checkpoint_every=50, preview_every=100,
    ),
}


def _size(text: str) -> tuple[int, int]:
    items = [v for v in text.replace(",", "x").split("x") if v.strip()]
    if len(items) != 2:
        raise ValueError("expected WxH")
    return int(items[0]), int(items[1])


def _parse_value(text: str, kind: str, key: str):
    """``text`` -> a value of the field's annotated type ``kind`` (:func:`field_types`): bool,
    int, float, str, ``str | None`` (``none`` or empty: None), ``tuple[int, int]`` (``WxH``),
    ``tuple[tuple[int, int], ...]`` (``WxH,WxH``), ``tuple[int, ...]`` / ``tuple[str, ...]``
    (comma-separated). Raises :class:`TrainError` (one line)."""
    t = text.strip()
    items = [v.strip() for v in t.split(",") if v.strip()]
    try:
        if kind == "bool":
            if t.lower() in ("1", "true", "yes", "on"):
                return True
            if t.lower() in ("0", "false", "no", "off"):
                return False
            raise ValueError("expected true or false")
        parse = {"int": int, "float": float, "str": lambda v: v,
                 "str | None": lambda v: None if v.lower() in ("", "none") else v,
                 "tuple[int, int]": _size,
                 "tuple[tuple[int, int], ...]": lambda v: tuple(_size(x) for x in items),
                 "tuple[int, ...]": lambda v: tuple(int(x) for x in items),
                 "tuple[str, ...]": lambda v: tuple(items)}.get(kind)
        if parse is None:
            raise TrainError(f"{key}: cannot be set from the command line")
        return parse(t)
    except ValueError as err:
        raise TrainError(f"{key}={text}: {err}") from None


def format_value(value, kind: str) -> str:
    """A value as :func:`_parse_value` reads it back (the inverse, for command lines)."""
    if kind == "tuple[int, int]":
        return "x".join(str(v) for v in value)
    if kind == "tuple[tuple[int, int], ...]":
        return ",".join("x".join(str(v) for v in s) for s in value)
    if isinstance(value, (tuple, list)):
        return ",".join(str(v) for v in value)
    if isinstance(value, bool):
        return "true" if value else "false"
    return "none" if value is None else str(value)


def field_types(cls) -> dict[str, str]:
    """field name -> its annotation as written (``from __future__ import annotations`` keeps
    them as strings): what the parser dispatches on."""
    return {f.name: str(f.type) for f in dataclasses.fields(cls)}


def apply_overrides(cfg: TrainConfig, overrides) -> TrainConfig:
    """``["lr=3e-4", "batch_size=8", "model.dropout=0", ...]`` (or a dict of values) -> a new
    config. Raises :class:`TrainError` (one line) for unknown keys and bad values."""
    items = overrides.items() if isinstance(overrides, dict) else [(s.partition("=")[0], s.partition("=")[2]) for s in overrides]
    fields = {f.name: f for f in dataclasses.fields(TrainConfig)}
    model_fields = {f.name: f for f in dataclasses.fields(ModelConfig)}
    changes, model_changes = {}, dict(cfg.model_overrides)
    for raw_key, value in items:
        key = raw_key.strip().replace("-", "_")
        if key.startswith("model."):
            name = key[len("model."):]
            if name in DATA_DRIVEN_MODEL_FIELDS:
                raise TrainError(f"{key}: set {DATA_DRIVEN_MODEL_FIELDS[name]} instead (the data pipeline and the "
                                 "network both use it, and the checkpoint records it for inference)")
            if name not in model_fields:
                raise TrainError(f"unknown model field {name!r}; choose from {', '.join(model_fields)}")
            model_changes[name] = _parse_value(value, field_types(ModelConfig)[name], key) if isinstance(value, str) else value
        elif key in fields and key != "model_overrides":
            changes[key] = _parse_value(value, field_types(TrainConfig)[key], key) if isinstance(value, str) else value
        else:
            raise TrainError(f"unknown training field {raw_key!r}; choose from {', '.join(k for k in fields if k != 'model_overrides')} "
                             "or model.<field>")
    out = dataclasses.replace(cfg, **changes, model_overrides=model_changes)
    validate(out)
    return out


def config_from_dict(d: dict, notes: list | None = None) -> TrainConfig:
    """The inverse of ``TrainConfig.to_dict`` (lists back to tuples). Configs saved by earlier
    versions are brought up to date, with one line per change appended to ``notes``: no ``split``
    means the shuffle split they trained with, and a model override of a data-driven field
    (:data:`DATA_DRIVEN_MODEL_FIELDS`, once allowed) becomes the run's own value, since the
    saved network was built with it; the data pipeline then follows the network."""
    fields = {f.name for f in dataclasses.fields(TrainConfig)}
    unknown = sorted(set(d) - fields)
    if unknown:
        raise TrainError(f"saved training config has unknown fields: {', '.join(unknown)}")
    tup = lambda v: tuple(tup(x) for x in v) if isinstance(v, list) else v  # noqa: E731
    d = {"split": "shuffle", **d}  # a run saved before the hash split keeps the split it trained with
    model_overrides = dict(d.get("model_overrides") or {})
    for name, run_field in DATA_DRIVEN_MODEL_FIELDS.items():
        if name in model_overrides:
            value = model_overrides.pop(name)
            if notes is not None and tup(value) != tup(d.get(run_field)):
                shown = lambda v: "x".join(map(str, v)) if isinstance(v, (list, tuple)) else str(v)  # noqa: E731
                notes.append(f"the saved config set model.{name}={shown(value)}, from before one value drove the "
                             f"network and the data: {run_field} is now {shown(value)} for both (the data used {shown(d.get(run_field))})")
            d = {**d, run_field: value, "model_overrides": model_overrides}
    return TrainConfig(**{k: (tup(v) if isinstance(v, list) else v) for k, v in d.items()})


def validate(cfg: TrainConfig) -> None:
    """Raise :class:`TrainError` (one line) for a config that cannot run."""
    both = sorted(set(cfg.model_overrides) & set(DATA_DRIVEN_MODEL_FIELDS))
    if both:  # e.g. a hand-edited config.json: the network and the data would disagree
        raise TrainError(f"model.{both[0]}: set {DATA_DRIVEN_MODEL_FIELDS[both[0]]} instead (one value for the data and the network)")
    try:
        cfg.model_config()
    except (ValueError, TypeError) as err:
        raise TrainError(f"model config: {err}") from None
    checks = [(cfg.precision in PRECISIONS, f"precision must be one of {PRECISIONS}"),
              (cfg.device in ("auto", "cpu", "cuda"), "device must be auto, cpu or cuda"),
              (cfg.batch_size >= 1 and cfg.epochs >= 1 and cfg.num_lines >= 1, "batch_size, epochs, num_lines must be >= 1"),
              (cfg.epoch_size >= 0 and cfg.val_size >= 0 and cfg.num_workers >= 0, "epoch_size, val_size, num_workers must be >= 0"),
              (cfg.log_every >= 1 and cfg.val_every >= 1, "log_every and val_every must be >= 1"),
              (len(cfg.input_size) == 2 and min(cfg.input_size) >= 32, "input_size must be W,H of at least 32 px"),
              (0.0 < cfg.val_fraction < 1.0, "val_fraction must lie in (0, 1)"),
              (cfg.split in ("hash", "shuffle"), "split must be hash or shuffle"),
              (cfg.init_layers in ("strict", "map", "partial"), "init_layers must be strict, map or partial"),
              (cfg.norm_stats in ("auto", "estimate", "keep"), "norm_stats must be auto, estimate or keep"),
              (cfg.backbone_norm in ("frozen", "batch"), "backbone_norm must be frozen or batch"),
              (cfg.model_config().train_backbone or not cfg.train_stem, "train_stem needs model.train_backbone=true"),
              (0.0 <= cfg.line_dropout <= 1.0, "line_dropout must lie in [0, 1]"),
              (0 <= cfg.preview_samples <= 8, "preview_samples must lie in 0..8"),
              (cfg.lr > 0 and cfg.lr_backbone >= 0 and cfg.weight_decay >= 0 and cfg.clip_max_norm >= 0, "lrs, weight decay and clip must be >= 0"),
              (len(cfg.data) > 0, "give at least one data source")]
    for ok, message in checks:
        if not ok:
            raise TrainError(message)
    try:
        cfg.augmentation()
    except ValueError as err:
        raise TrainError(f"augment: {err}") from None
    from ..data.sources import SourceError, parse_source

    try:
        specs = [parse_source(spec) for spec in tuple(cfg.data) + tuple(cfg.val)]
    except SourceError as err:
        raise TrainError(str(err)) from None
    if any(s.kind != "list" for s in specs[len(cfg.data):]):
        raise TrainError("val sources are lists (val=list:PATH); held-out panoramas and synthetic scenes come from data")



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
            parts += [f"--{f.name.replace('_', '-')}", format_value(ours, str(f.type))]
    for k, v in sorted(cfg.model_overrides.items()):
        parts += ["--set", f"model.{k}={format_value(v, field_types(ModelConfig)[k])}"]
    return shlex.join(parts)


__all__ = ["DATA_DRIVEN_MODEL_FIELDS", "FIELD_HELP", "PRECISIONS", "RECIPES", "TrainConfig", "TrainError", "apply_overrides", "config_from_dict",
           "train_command", "validate"]
