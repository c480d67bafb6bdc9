"""The CTRL-C network (ResNet + DETR transformer with 3 queries and line tokens).

Reference implementation: jwlee-vcl/CTRL-C (Apache-2.0). Parameter names equal the official
state-dict keys; see docs/MODEL.md.

``configs`` (``ModelConfig``, ``config_names``, ``get_config``) is plain Python; the network's
names import torch on first use, so reading a config or building a command line starts fast.
"""

from __future__ import annotations

import importlib

from .configs import ModelConfig, config_names, get_config

_LAZY = {"CTRLC": "ctrlc", "CTRLCOutput": "ctrlc", "build_model": "ctrlc", "structure_tensor": "ctrlc",
         "CheckpointError": "official", "build_model_from_official_checkpoint": "official",
         "load_official_state_dict": "official"}


def __getattr__(name: str):
    if name in _LAZY:
        return getattr(importlib.import_module(f".{_LAZY[name]}", __package__), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = [
    "CTRLC", "CTRLCOutput", "CheckpointError", "ModelConfig", "build_model",
    "build_model_from_official_checkpoint", "config_names", "get_config",
    "load_official_state_dict", "structure_tensor",
]
