"""Model configurations for CTRL-C.

Every size of the network is a field of :class:`ModelConfig`; named presets are returned by
:func:`get_config`. The ``paper`` preset reproduces the official ``config-files/ctrl-c.yaml`` of
jwlee-vcl/CTRL-C (Apache-2.0) together with the defaults of its ``config/defaults.py`` and the
hard-coded choices of its ``models/`` (sine position embedding with ``normalize=True``,
decoder ``return_intermediate=True``).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

_BACKBONE_CHANNELS = {"resnet18": 512, "resnet34": 512, "resnet50": 2048}  # after layer4; half after layer3


def feature_stride(dilation: bool, backbone_layers: int = 4) -> int:
    """Input pixels per feature cell of the ResNet backbone: 32, or 16 with layer4 dilated or
    without layer4 (``backbone_layers=3``)."""
    return 16 if dilation or backbone_layers == 3 else 32
STRUCTURE_TENSOR_ORDERS = ("official", "paper")


@dataclass(frozen=True)
class ModelConfig:
    """All hyper-parameters of the CTRL-C network.

    Attributes:
        backbone: torchvision ResNet name (``resnet18``, ``resnet34`` or ``resnet50``).
        dilation: replace the stride of ``layer4`` with dilation: stride-16 features, twice
            the attention grid of the same input (not in the official code, whose checkpoints
            have False; ResNet-18/34 dilate as ``resnet.BasicBlock`` says).
        backbone_layers: ResNet stages kept: 4 (official) or 3, a shallower backbone that stops
            after ``layer3`` (stride-16 features with half layer4's channels; not in the official
            code; no ``dilation``, which acts on layer4).
        train_backbone: if False every backbone parameter is frozen; if True only
            ``layer2``-``layer4`` train (official rule: conv1, bn1 and layer1 are always frozen).
        hidden_dim: transformer width ``d_model``.
        nheads: attention heads.
        enc_layers, dec_layers: number of encoder / decoder layers.
        dim_feedforward: hidden size of the feed-forward blocks.
        dropout: dropout in attention weights and feed-forward blocks (training only).
        activation: feed-forward activation (``relu`` or ``gelu``).
        pre_norm: pre-LayerNorm layers (official default False: post-norm).
        num_queries: learned queries; CTRL-C uses exactly 3 (zenith VP, FoV, horizon).
        max_lines: number of line tokens the data pipeline pads to (informational; the network
            accepts any N, including 0).
        use_structure_tensor: feed the 6-vector structure tensor of each line instead of (a,b,c).
        structure_tensor_order: ``official`` (aa, ab, bb, bc, cc, ca) as in the official code and
            its checkpoints, or ``paper`` (aa, ab, ac, bb, bc, cc) as in the paper's equation.
        aux_loss: expose the outputs of all but the last decoder layer as official ``aux_outputs``.
        pos_normalize: sine position embedding normalised to [0, pos_scale] (official True).
        pos_temperature: sine position embedding temperature.
        pos_scale: scale used when ``pos_normalize``.
        channels_last: run the backbone in ``torch.channels_last`` memory format.
        input_size: (W, H) pixels of the network input the weights were trained at (official
            512x512); inference resizes images to it (``calibrate.Calibrator``). Training sets it.
    """

    backbone: str = "resnet50"
    dilation: bool = False
    backbone_layers: int = 4
    train_backbone: bool = True
    hidden_dim: int = 256
    nheads: int = 8
    enc_layers: int = 6
    dec_layers: int = 6
    dim_feedforward: int = 2048
    dropout: float = 0.1
    activation: str = "relu"
    pre_norm: bool = False
    num_queries: int = 3
    max_lines: int = 512
    use_structure_tensor: bool = True
    structure_tensor_order: str = "official"
    aux_loss: bool = True
    pos_normalize: bool = True
    pos_temperature: float = 10000.0
    pos_scale: float = 2 * math.pi
    channels_last: bool = False
    input_size: tuple = (512, 512)

    def __post_init__(self) -> None:
        object.__setattr__(self, "input_size", tuple(int(v) for v in self.input_size))  # lists from JSON
        if len(self.input_size) != 2 or min(self.input_size) < 32:
            raise ValueError(f"input_size must be (W, H) of at least 32 px, got {self.input_size}")
        if self.backbone not in _BACKBONE_CHANNELS:
            raise ValueError(f"backbone must be one of {sorted(_BACKBONE_CHANNELS)}, got {self.backbone!r}")
        if self.backbone_layers not in (3, 4):
            raise ValueError(f"backbone_layers must be 3 or 4, got {self.backbone_layers}")
        if self.backbone_layers == 3 and self.dilation:
            raise ValueError("dilation acts on layer4: it needs backbone_layers=4")
        if self.hidden_dim % self.nheads:
            raise ValueError(f"hidden_dim {self.hidden_dim} is not divisible by nheads {self.nheads}")
        if self.hidden_dim % 2:
            raise ValueError("hidden_dim must be even (half for y, half for x position features)")
        if self.num_queries != 3:
            raise ValueError("CTRL-C uses exactly 3 queries (zvp, fovy, horizon)")
        if self.enc_layers < 0 or self.dec_layers < 1:
            raise ValueError("need enc_layers >= 0 and dec_layers >= 1")
        if self.structure_tensor_order not in STRUCTURE_TENSOR_ORDERS:
            raise ValueError(f"structure_tensor_order must be one of {STRUCTURE_TENSOR_ORDERS}")
        if self.activation not in ("relu", "gelu"):
            raise ValueError(f"activation must be relu or gelu, got {self.activation!r}")

    @property
    def feature_stride(self) -> int:
        """Input pixels per cell of the backbone's last feature map (the encoder's and the
        attention maps' grid): 32, or 16 with ``dilation`` or ``backbone_layers=3``."""
        return feature_stride(self.dilation, self.backbone_layers)

    @property
    def num_channels(self) -> int:
        """Channels of the backbone's last feature map (input of ``input_proj``)."""
        return _BACKBONE_CHANNELS[self.backbone] // (2 if self.backbone_layers == 3 else 1)

    @property
    def line_dim(self) -> int:
        """Size of one line token before ``input_line_proj`` (6 with structure tensor, else 3)."""
        return 6 if self.use_structure_tensor else 3

    def replace(self, **changes) -> "ModelConfig":
        """A copy with some fields changed (validated again)."""
        return dataclasses.replace(self, **changes)


_CONFIGS = {
    # Official ctrl-c.yaml + defaults.py (462 state-dict entries, 41.3 M parameters).
    "paper": ModelConfig(),
    # A network that trains on a laptop CPU: 11.7 M backbone + ~0.8 M transformer.
    "cpu-small": ModelConfig(
        backbone="resnet18", hidden_dim=128, nheads=4, enc_layers=3, dec_layers=3,
        dim_feedforward=512,
    ),
    # The configuration of shared/fixtures/official_ctrlc/ctrlc_official_tiny.npz. Its README
    # says "sine position embedding (not normalized)", but the stored outputs are reproduced
    # bit for bit only with normalize=True, which the official build_position_encoding
    # hard-codes; with normalize=False the outputs differ by ~2e-2.
    "official-tiny": ModelConfig(
        backbone="resnet18", hidden_dim=64, nheads=4, enc_layers=2, dec_layers=2,
        dim_feedforward=128,
    ),
}


def config_names() -> tuple[str, ...]:
    """Names accepted by :func:`get_config`."""
    return tuple(_CONFIGS)


def get_config(name: str, **overrides) -> ModelConfig:
    """The named :class:`ModelConfig` (``paper``, ``cpu-small``, ``official-tiny``), optionally
    with some fields overridden, e.g. ``get_config("paper", dropout=0.0)``."""
    try:
        cfg = _CONFIGS[name]
    except KeyError:
        raise ValueError(f"unknown model config {name!r}; choose from {config_names()}") from None
    return cfg.replace(**overrides) if overrides else cfg
