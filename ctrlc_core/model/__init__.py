"""The CTRL-C network (ResNet + DETR transformer with 3 queries and line tokens).

Reference implementation: jwlee-vcl/CTRL-C (Apache-2.0). Parameter names equal the official
state-dict keys; see docs/MODEL.md.
"""

from .configs import ModelConfig, config_names, get_config
from .ctrlc import CTRLC, CTRLCOutput, build_model, structure_tensor
from .official import CheckpointError, build_model_from_official_checkpoint, load_official_state_dict

__all__ = [
    "CTRLC", "CTRLCOutput", "CheckpointError", "ModelConfig", "build_model",
    "build_model_from_official_checkpoint", "config_names", "get_config",
    "load_official_state_dict", "structure_tensor",
]
