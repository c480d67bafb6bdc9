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
import tempfile
from collections.abc import Mapping
from os import PathLike
from pathlib import Path

import torch

from .configs import ModelConfig, get_config
from .ctrlc import CTRLC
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
        obj = read_checkpoint(p)
    except Exception as err:  # torch raises many types for non-checkpoints
        first = str(err).strip().splitlines()[0] if str(err).strip() else ""
        raise CheckpointLoadError(f"{p}: not a readable PyTorch checkpoint ({type(err).__name__}: {first[:160]})") from err
    if not isinstance(obj, Mapping):
        raise CheckpointLoadError(f"{p}: not a checkpoint (a {type(obj).__name__}, expected a dict)")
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
        with torch.device("meta"):
            model = CTRLC(cfg)
    except (ValueError, TypeError) as err:  # a config field of the wrong type or value
        first = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
        raise CheckpointLoadError(f"{p}: invalid model config: {first[:200]}") from err
    # Our own checkpoints store input_line_proj in the order their config names; weights from
    # anywhere else are official and must meet a model in the official structure-tensor order.
    ours = obj.get("format") == CHECKPOINT_FORMAT and name == "checkpoint config"
    try:
        model.to_empty(device="cpu")
        load_official_state_dict(model, obj, require_official_order=not ours)
    except CheckpointError as err:
        raise CheckpointLoadError(f"{p}: checkpoint does not match the {name} architecture "
                                  f"({cfg.backbone}, hidden {cfg.hidden_dim}, {cfg.enc_layers}+{cfg.dec_layers} layers): "
                                  f"{_summary(err)}", detail=str(err)) from err
    return model.eval(), name
