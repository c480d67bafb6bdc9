"""Checkpoint I/O: this project's checkpoints and official CTRL-C ones, loaded strictly.

Ours: ``{"format": CHECKPOINT_FORMAT, "config": ModelConfig fields, "model": state dict, ...}``
(``save_checkpoint``), readable with ``torch.load(weights_only=True)``. Official ones:
``{"model": state dict, "cfg": yacs config, ...}``; the state-dict keys are the official ones in
both (``official.py``). Errors are one-line :class:`CheckpointLoadError`.
"""

from __future__ import annotations

import contextlib
import dataclasses
import os
import pickle
import re
import tempfile
import warnings
from collections.abc import Mapping
from os import PathLike
from pathlib import Path

import torch

from ..jsonable import json_ready
from .configs import ModelConfig, get_config
from .ctrlc import CTRLC
from .shipped import SHIPPED_CHECKPOINT_NAME, SHIPPED_ENV, WEIGHTS_DIR, shipped_checkpoint, shipped_note  # noqa: F401
from .official import CheckpointError, load_official_state_dict, read_checkpoint

CHECKPOINT_FORMAT = "ctrlc-checkpoint-v1"


class CheckpointLoadError(ValueError):
    """A checkpoint that cannot be used (unreadable or of another architecture). One line.
    ``detail`` holds the full :class:`CheckpointError` text when there is one."""

    def __init__(self, message: str, detail: str = ""):
        super().__init__(message)
        self.detail = detail


def save_checkpoint(model: CTRLC, path: str | PathLike, **extra) -> None:
    """Save ``model`` in this project's format: ``{"format", "config", "model"}`` (+ ``extra``),
    readable with ``torch.load(weights_only=True)``; ``model`` is the official-key state dict.
    Written atomically (a temporary file beside ``path``, then a rename), so an interrupted save
    never leaves a broken checkpoint."""
    payload = {"format": CHECKPOINT_FORMAT, "config": dataclasses.asdict(model.config),
               "model": model.state_dict(), **extra}
    atomic_torch_save(payload, path)


def atomic_torch_save(obj, path: str | PathLike) -> None:
    """``torch.save(obj, path)`` through a temporary file in the same folder and ``os.replace``."""
    path = Path(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as fh:
            torch.save(obj, fh)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise


def _config_from_official_cfg(cfg: Mapping) -> ModelConfig | None:
    """The official yacs config (rebuilt as nested dicts) -> ModelConfig, or None."""
    try:
        m = cfg["MODELS"]
        t = m["TRANSFORMER"]
        kw = dict(backbone=str(m["BACKBONE"]), hidden_dim=int(t["HIDDEN_DIM"]), nheads=int(t["NHEADS"]),
                  enc_layers=int(t["ENC_LAYERS"]), dec_layers=int(t["DEC_LAYERS"]),
                  dim_feedforward=int(t["DIM_FEEDFORWARD"]), dropout=float(t["DROPOUT"]),
                  pre_norm=bool(t["PRE_NORM"]), num_queries=int(t["NUM_QUERIES"]),
                  use_structure_tensor=bool(m.get("USE_STRUCTURE_TENSOR", True)))
    except (KeyError, TypeError, ValueError):
        return None
    return get_config("paper", **kw, structure_tensor_order="official")  # ValueError: bad values


def _config_from_ours(d: Mapping) -> ModelConfig:
    fields = {f.name for f in dataclasses.fields(ModelConfig)}
    unknown = sorted(set(d) - fields)
    if unknown:
        raise CheckpointLoadError(f"checkpoint config has unknown fields: {', '.join(unknown)}")
    return ModelConfig(**dict(d))


def _listing(items: list[str], limit: int = 5) -> str:
    more = f", ... ({len(items) - limit} more)" if len(items) > limit else ""
    return ", ".join(items[:limit]) + more


def _summary(err: CheckpointError) -> str:
    """One line naming the first few keys of each kind (the full list is the error's ``detail``)."""
    parts = []
    if err.missing:
        parts.append(f"{len(err.missing)} missing key(s): {_listing(list(err.missing))}")
    if err.unexpected:
        parts.append(f"{len(err.unexpected)} unexpected key(s): {_listing(list(err.unexpected))}")
    if err.mismatched:
        shapes = [f"{k} {tuple(a)} vs {tuple(b)}" for k, a, b in err.mismatched]
        parts.append(f"{len(err.mismatched)} shape mismatch(es) (checkpoint vs model): {_listing(shapes)}")
    if not parts:
        parts.append(str(err).splitlines()[-1].strip())
    return "; ".join(parts)


_ANSI = re.compile(r"\x1b\[[0-9;]*m")
_REASON_CHARS = 240


def unreadable_reason(path: Path, err: BaseException) -> str:
    """Why ``torch.load`` could not read ``path``, as one complete phrase. torch's messages run to
    several sentences and lines, mostly advice (the weights_only ones); the sentence that names
    the cause is kept whole, after what the file's first bytes say it is."""
    try:
        with open(path, "rb") as fh:
            head = fh.read(4)
    except OSError as os_err:
        return f"cannot read it: {os_err.strerror or os_err}"
    if not head:
        return "the file is empty"
    cause = _torch_cause(err)
    refused = isinstance(err, pickle.UnpicklingError) and "Unsupported global" in str(err)
    if refused:  # readable, but it holds code references (weights_only=True loads plain data only)
        what = "it holds Python objects besides weights, which are not loaded"
    elif head.startswith(b"PK"):  # torch's zip format
        what = "a damaged or truncated zip archive"
    elif head[0] == 0x80:  # a pickle (torch's legacy format)
        what = "a truncated pickle" if isinstance(err, EOFError) or "EOF" in str(err) else "a pickle torch cannot load"
    else:
        what = "neither a zip archive nor a pickle"
    return f"{what}; torch says: {cause}" if cause else what


def _torch_cause(err: BaseException) -> str:
    text = _ANSI.sub("", str(err))
    unpickler = re.search(r"WeightsUnpickler error:(.*?)(?:Check the documentation|$)", text, re.S)
    if unpickler and unpickler.group(1).strip():
        text = unpickler.group(1)
    text = re.sub(r"^\s*\[enforce fail at [^\]]*\]\s*\.?\s*", "", text)  # c10's source location
    line = next((ln.strip() for ln in text.splitlines() if ln.strip()), "")
    sentence = " ".join(re.split(r"(?<=[.!?])\s+(?=[A-Z])", line, maxsplit=1)[0].split()).rstrip(".")
    if len(sentence.split()) < 2:  # e.g. KeyError '101', EOFError
        sentence = f"{type(err).__name__} {sentence}".strip()
    if len(sentence) > _REASON_CHARS:  # at a word boundary
        sentence = sentence[:_REASON_CHARS].rsplit(" ", 1)[0] + " ..."
    return sentence


def _holds_weights(obj: Mapping) -> bool:
    """A state dict (some tensor values) or a non-empty ``model`` entry."""
    if isinstance(obj.get("model"), Mapping):
        return bool(obj["model"])
    return any(isinstance(v, torch.Tensor) for v in obj.values())


def load_model(path: str | PathLike, config: str | ModelConfig | None = None) -> tuple[CTRLC, str]:
    """Load a checkpoint (ours or official) into a new CTRLC in eval mode, strictly.

    The architecture is, in order: ``config`` (a name or ModelConfig) if given; the ``config``
    entry of our checkpoints; the ``cfg`` entry of official checkpoints; else ``paper``.
    Returns ``(model, description of the config)``.

    Raises:
        CheckpointLoadError: one line; unreadable file, or a state dict of another architecture.
    """
    p = Path(path)
    if not p.is_file():
        raise CheckpointLoadError(f"{p}: checkpoint not found")
    try:
        with warnings.catch_warnings():  # torch warns (several lines) about some non-checkpoints before failing
            warnings.simplefilter("ignore")
            obj = read_checkpoint(p)
    except Exception as err:  # torch raises many types for non-checkpoints
        raise CheckpointLoadError(f"{p}: not a readable PyTorch checkpoint ({unreadable_reason(p, err)})",
                                  detail=str(err)) from err
    if not isinstance(obj, Mapping):
        raise CheckpointLoadError(f"{p}: not a checkpoint (a {type(obj).__name__}, expected a dict)")
    if not _holds_weights(obj):
        keys = [str(k) for k in obj]
        held = "an empty 'model' entry" if "model" in obj else f"only {_listing(keys)}" if keys else "an empty dict"
        raise CheckpointLoadError(f"{p}: a PyTorch file without model weights (expected a state dict or a 'model' entry, "
                                  f"found {held})")
    try:
        if isinstance(config, str):
            cfg, name = get_config(config), config
        elif isinstance(config, ModelConfig):
            cfg, name = config, "given config"
        elif isinstance(obj.get("config"), Mapping):
            cfg, name = _config_from_ours(obj["config"]), "checkpoint config"
        elif isinstance(obj.get("cfg"), Mapping) and _config_from_official_cfg(obj["cfg"]) is not None:
            cfg, name = _config_from_official_cfg(obj["cfg"]), "official checkpoint cfg"
        else:
            cfg, name = get_config("paper"), "paper"
        # Built on the CPU, not on the meta device: the random init costs 0.1-0.3 s, while the
        # meta device's normal_ (nn.Embedding) imports torch._dynamo, ~0.9 s once per process.
        with torch.no_grad(), torch.random.fork_rng(devices=[]):  # the caller's random stream stays as it was
            model = CTRLC(cfg)
    except (ValueError, TypeError) as err:  # a config field of the wrong type or value
        first = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
        raise CheckpointLoadError(f"{p}: invalid model config: {first[:200]}") from err
    # Our own checkpoints store input_line_proj in the order their config names; weights from
    # anywhere else are official and must meet a model in the official structure-tensor order.
    ours = obj.get("format") == CHECKPOINT_FORMAT and name == "checkpoint config"
    try:
        load_official_state_dict(model, obj, require_official_order=not ours)
    except CheckpointError as err:
        raise CheckpointLoadError(f"{p}: checkpoint does not match the {name} architecture "
                                  f"({cfg.backbone}, hidden {cfg.hidden_dim}, {cfg.enc_layers}+{cfg.dec_layers} layers): "
                                  f"{_summary(err)}", detail=str(err)) from err
    return model.eval(), name


# ---------------------------------------------------------------------------------------------
# Exported weights (what ships in weights/) and the shipped demo checkpoint
# ---------------------------------------------------------------------------------------------

# The shipped demo checkpoint's lookup lives in shipped.py (no torch); re-exported here.


def export_checkpoint(source: str | PathLike, out: str | PathLike, fp16: bool = False,
                      provenance: Mapping | None = None) -> dict:
    """Write the weights of ``source`` (our checkpoint, e.g. a run's ``best.pth``) to ``out``
    for shipping: ``{"format", "config", "model", "weights_dtype", "provenance"}``, nothing of
    the optimizer, scheduler or RNG states. ``fp16``: floating tensors stored as float16
    (:func:`load_model` casts them back to float32). ``provenance`` (plain JSON-like values,
    e.g. the training command and log summary) is stored with what the source checkpoint says:
    its ``train_config``, ``step``, ``epoch``, validation ``metrics``; plus the export date, the
    torch version and the source file name. Written atomically, and only once the new file is
    checked to load strictly with :func:`load_model` (an existing ``out`` is kept otherwise). -> the stored provenance.

    Raises:
        CheckpointLoadError: ``source`` unreadable or not one of this project's checkpoints.
    """
    import datetime

    src = Path(source)
    model, _ = load_model(src)  # strict: only a complete, matching state dict is exported
    obj = read_checkpoint(src)
    if obj.get("format") != CHECKPOINT_FORMAT:
        raise CheckpointLoadError(f"{src}: not a checkpoint of this project (format {obj.get('format')!r}); "
                                  "official checkpoints load as they are with `checkpoint`")
    dtype = torch.float16 if fp16 else torch.float32
    state = {k: (v.detach().to(dtype) if v.is_floating_point() else v.detach()).contiguous().clone()
             for k, v in model.state_dict().items()}
    prov = {"source": src.name, "exported": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
            "torch": str(torch.__version__), "step": obj.get("step"), "epoch": obj.get("epoch"),
            "train_config": obj.get("train_config"), "val_metrics": obj.get("metrics"),
            "held_out": obj.get("held_out"), **dict(provenance or {})}
    payload = {"format": CHECKPOINT_FORMAT, "config": dataclasses.asdict(model.config), "model": state,
               "weights_dtype": str(dtype).removeprefix("torch."), "provenance": json_ready(prov)}
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    staged = out.with_name(f".{out.name}.export")
    try:
        atomic_torch_save(payload, staged)
        os.chmod(staged, 0o644)  # a file to ship, not a private temporary
        load_model(staged)  # what was written must load strictly (and with weights_only) before it replaces anything
        os.replace(staged, out)
    finally:
        staged.unlink(missing_ok=True)
    return payload["provenance"]


def checkpoint_provenance(path: str | PathLike) -> dict | None:
    """The ``provenance`` entry of an exported checkpoint (:func:`export_checkpoint`), else None."""
    obj = read_checkpoint(path)
    prov = obj.get("provenance") if isinstance(obj, Mapping) else None
    return dict(prov) if isinstance(prov, Mapping) else None
