"""Loading official CTRL-C checkpoints (jwlee-vcl/CTRL-C, Apache-2.0) into :class:`CTRLC`.

Our parameter names ARE the official state-dict keys, so no key map is needed. Loading is
strict: every missing key, unexpected key and shape mismatch is collected and reported in one
:class:`CheckpointError`. The only entries dropped silently are ``*.num_batches_tracked``
counters of FrozenBatchNorm2d layers (the official FrozenBatchNorm2d drops them too) and a
``module.`` prefix present on every key (DistributedDataParallel).

Official checkpoints are ``torch.save``d dicts ``{"model", "optimizer", "lr_scheduler",
"epoch", "cfg"}`` where ``cfg`` is a ``yacs.config.CfgNode``. They are read with
``weights_only=True`` (no code execution); the CfgNode is rebuilt as a plain OrderedDict so yacs
need not be installed.
"""

from __future__ import annotations

from collections import OrderedDict
from collections.abc import Mapping
from os import PathLike

import torch
from torch import Tensor, nn

from .configs import ModelConfig, get_config
from .ctrlc import CTRLC


class CheckpointError(ValueError):
    """A checkpoint does not match the model. ``missing``, ``unexpected`` (key lists) and
    ``mismatched`` (list of ``(key, checkpoint_shape, model_shape)``) say why."""

    def __init__(self, missing=(), unexpected=(), mismatched=(), note: str = ""):
        self.missing = list(missing)
        self.unexpected = list(unexpected)
        self.mismatched = list(mismatched)
        lines = [note] if note else []
        if self.missing:
            lines.append(f"{len(self.missing)} missing key(s): " + ", ".join(self.missing))
        if self.unexpected:
            lines.append(f"{len(self.unexpected)} unexpected key(s): " + ", ".join(self.unexpected))
        if self.mismatched:
            lines.append(f"{len(self.mismatched)} shape mismatch(es): " + ", ".join(
                f"{k} (checkpoint {tuple(a)} vs model {tuple(b)})" for k, a, b in self.mismatched))
        super().__init__("checkpoint does not match the model:\n  " + "\n  ".join(lines))


def read_checkpoint(path: str | PathLike) -> dict:
    """``torch.load`` an official (or our) checkpoint safely (``weights_only=True``, CPU)."""
    with torch.serialization.safe_globals([(OrderedDict, "yacs.config.CfgNode")]):
        return torch.load(path, map_location="cpu", weights_only=True)


def extract_state_dict(obj) -> dict[str, Tensor]:
    """The model state dict inside a checkpoint dict (key ``model``) or a raw state dict."""
    if not isinstance(obj, Mapping):
        raise CheckpointError(note=f"expected a state dict or a checkpoint dict, got {type(obj).__name__}")
    if "model" in obj and isinstance(obj["model"], Mapping):
        obj = obj["model"]
    bad = [k for k, v in obj.items() if not isinstance(v, Tensor)]
    if bad:
        raise CheckpointError(note="non-tensor entries: " + ", ".join(map(str, bad)))
    state = dict(obj)
    if state and all(k.startswith("module.") for k in state):
        state = {k[len("module."):]: v for k, v in state.items()}
    return state


def load_official_state_dict(model: CTRLC, state_dict_or_path, require_official_order: bool = True) -> CTRLC:
    """Strictly load official weights into ``model`` (in place; returns it).

    Args:
        model: a :class:`CTRLC` whose config matches the checkpoint (e.g. ``paper`` for the
            published GSV / SUN360 checkpoints). It must use the official structure-tensor order
            when it uses the structure tensor, since ``input_line_proj.weight`` is laid out in it.
        state_dict_or_path: a checkpoint path, a checkpoint dict with the state dict under
            ``model`` (``torch.load(path, map_location="cpu", weights_only=True)``), or a raw state
            dict. Floating values are cast to the model's dtype (e.g. float16 fixtures).
        require_official_order: refuse a model in the paper structure-tensor order (official
            weights are laid out in the official order). Only this project's own checkpoints,
            saved from a paper-order model, pass False.

    Raises:
        CheckpointError: listing all missing / unexpected keys and wrong shapes.
    """
    cfg = model.config
    if require_official_order and cfg.use_structure_tensor and cfg.structure_tensor_order != "official":
        raise CheckpointError(note="official weights need structure_tensor_order='official' "
                                   f"(model uses {cfg.structure_tensor_order!r})")
    obj = state_dict_or_path
    if isinstance(obj, (str, PathLike)):
        obj = read_checkpoint(obj)
    state = extract_state_dict(obj)
    own = model.state_dict()
    # FrozenBatchNorm2d has no counter; the official loader drops it as well.
    state = {k: v for k, v in state.items() if not (k.endswith(".num_batches_tracked") and k not in own)}

    missing = [k for k in own if k not in state]
    unexpected = [k for k in state if k not in own]
    mismatched = [(k, tuple(state[k].shape), tuple(own[k].shape))
                  for k in own if k in state and state[k].shape != own[k].shape]
    if missing or unexpected or mismatched:
        raise CheckpointError(missing, unexpected, mismatched)

    converted = {k: v.to(own[k].dtype) if v.is_floating_point() else v for k, v in state.items()}
    model.load_state_dict(converted, strict=True)
    return model


def build_model_from_official_checkpoint(path_or_state, config_name: str | ModelConfig = "paper",
                                         **overrides) -> CTRLC:
    """Build :class:`CTRLC` with the given config (forced to the official structure-tensor
    order), load an official checkpoint strictly and return it in eval mode.

    ``overrides`` change config fields, e.g. ``backbone="resnet18"`` for a custom run.
    """
    cfg = get_config(config_name) if isinstance(config_name, str) else config_name
    cfg = cfg.replace(structure_tensor_order="official", **overrides)
    state = path_or_state
    if isinstance(state, (str, PathLike)):
        state = read_checkpoint(state)
    with torch.device("meta"):  # no random init of 41 M parameters; the checkpoint supplies all
        model = CTRLC(cfg)
    _materialize(model)
    return load_official_state_dict(model, state).eval()


def _materialize(model: nn.Module) -> None:
    """Replace meta tensors by empty CPU storage (every entry is then overwritten by loading)."""
    model.to_empty(device="cpu")
