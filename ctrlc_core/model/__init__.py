"""The CTRL-C network (ResNet + DETR transformer with 3 queries and line tokens).

Reference implementation: jwlee-vcl/CTRL-C (Apache-2.0). Parameter names equal the official
state-dict keys; see docs/MODEL.md.

``configs`` (``ModelConfig``, ``config_names``, ``get_config``) is plain Python; the network's
names import torch on first use, so reading a config or building a command line starts fast.
"""

from __future__ import annotations

from ..lazy import lazy_exports
from .configs import ModelConfig, config_names, get_config

__getattr__, __dir__ = lazy_exports(__name__, __package__, {
    "CTRLC": "ctrlc", "CTRLCOutput": "ctrlc", "build_model": "ctrlc", "structure_tensor": "ctrlc",
    "CheckpointError": "official", "build_model_from_official_checkpoint": "official",
    "load_official_state_dict": "official"})


__all__ = [
    "CTRLC", "CTRLCOutput", "CheckpointError", "ModelConfig", "build_model",
    "build_model_from_official_checkpoint", "config_names", "get_config",
    "load_official_state_dict", "structure_tensor",
]
