"""ResNet-18/34/50 with torchvision's module names and computation, without importing torchvision.

``import torchvision`` loads every model family and ``torchvision.ops``, which pulls in
``torch._dynamo``: over a second of start-up on a 2-core machine for a backbone that is a few
dozen lines. This module builds the same network (He et al. 2016, torchvision's v1.5 variant:
the stride of a bottleneck on its 3x3 convolution), so torchvision and official CTRL-C state
dicts load strictly and give the same features (``tests/test_model.py`` compares with
torchvision's own ResNet on the same weights). Convolutions get torchvision's initialisation
(Kaiming normal, fan-out) from the same random draws, so a seeded init equals torchvision's
(tested); the norm layer is the caller's (``FrozenBatchNorm2d`` in CTRL-C).
There is no classifier: the backbone keeps only the stem and ``layer1``-``layer4``.
"""

from __future__ import annotations

from collections.abc import Callable

from torch import Tensor, nn


def conv3x3(cin: int, cout: int, stride: int = 1, dilation: int = 1) -> nn.Conv2d:
    return nn.Conv2d(cin, cout, 3, stride=stride, padding=dilation, dilation=dilation, bias=False)


def conv1x1(cin: int, cout: int, stride: int = 1) -> nn.Conv2d:
    return nn.Conv2d(cin, cout, 1, stride=stride, bias=False)


class BasicBlock(nn.Module):
    """Two 3x3 convolutions and the identity (ResNet-18/34). Dilation (torchvision's has none):
    ``dilation`` for the first convolution, ``dilation_after`` (default: the same) for the
    second, so that a layer whose stride became dilation computes the strided network's features
    exactly, on every other row and column (the "a trous" identity; tested): stride-16
    features from the same weights."""

    expansion = 1

    def __init__(self, cin: int, planes: int, stride: int, downsample: nn.Module | None, norm: Callable, dilation: int = 1,
                 dilation_after: int | None = None):
        super().__init__()
        self.conv1, self.bn1 = conv3x3(cin, planes, stride, dilation), norm(planes)
        self.relu = nn.ReLU(inplace=True)
        self.conv2, self.bn2 = conv3x3(planes, planes, 1, dilation if dilation_after is None else dilation_after), norm(planes)
        self.downsample, self.stride = downsample, stride

    def forward(self, x: Tensor) -> Tensor:
        identity = x if self.downsample is None else self.downsample(x)
        out = self.relu(self.bn1(self.conv1(x)))
        return self.relu(self.bn2(self.conv2(out)) + identity)


class Bottleneck(nn.Module):
    """1x1 reduce, 3x3 (strided, optionally dilated), 1x1 expand, and the identity (ResNet-50)."""

    expansion = 4

    def __init__(self, cin: int, planes: int, stride: int, downsample: nn.Module | None, norm: Callable, dilation: int = 1,
                 dilation_after: int | None = None):  # noqa: ARG002 (one 3x3: nothing follows it at another rate)
        super().__init__()
        self.conv1, self.bn1 = conv1x1(cin, planes), norm(planes)
        self.conv2, self.bn2 = conv3x3(planes, planes, stride, dilation), norm(planes)
        self.conv3, self.bn3 = conv1x1(planes, planes * self.expansion), norm(planes * self.expansion)
        self.relu = nn.ReLU(inplace=True)
        self.downsample, self.stride = downsample, stride

    def forward(self, x: Tensor) -> Tensor:
        identity = x if self.downsample is None else self.downsample(x)
        out = self.relu(self.bn1(self.conv1(x)))
        out = self.relu(self.bn2(self.conv2(out)))
        return self.relu(self.bn3(self.conv3(out)) + identity)


ARCHITECTURES = {"resnet18": (BasicBlock, (2, 2, 2, 2)), "resnet34": (BasicBlock, (3, 4, 6, 3)),
                 "resnet50": (Bottleneck, (3, 4, 6, 3))}


class ResNetBody(nn.Module):
    """Stem (``conv1``, ``bn1``, ``relu``, ``maxpool``) and ``layer1``-``layer4`` of a torchvision
    ResNet. ``dilate_layer4`` replaces the stride of ``layer4`` by dilation (torchvision's
    ``replace_stride_with_dilation=[False, False, True]``; for ResNet-18/34, which torchvision
    does not dilate, see ``BasicBlock``).
    forward: (B,3,H,W) -> (B,C,H/32,W/32) (H/16 with ``dilate_layer4``)."""

    def __init__(self, name: str, norm: Callable[[int], nn.Module], dilate_layer4: bool = False):
        super().__init__()
        if name not in ARCHITECTURES:
            raise ValueError(f"unsupported backbone {name!r}; one of {sorted(ARCHITECTURES)}")
        block, counts = ARCHITECTURES[name]
        self._norm, self._block, self._cin, self._dilation = norm, block, 64, 1
        self.conv1 = nn.Conv2d(3, 64, 7, stride=2, padding=3, bias=False)
        self.bn1 = norm(64)
        self.relu = nn.ReLU(inplace=True)
        self.maxpool = nn.MaxPool2d(3, stride=2, padding=1)
        self.layer1 = self._layer(64, counts[0])
        self.layer2 = self._layer(128, counts[1], stride=2)
        self.layer3 = self._layer(256, counts[2], stride=2)
        self.layer4 = self._layer(512, counts[3], stride=2, dilate=dilate_layer4)
        self.num_channels = 512 * block.expansion
        # torchvision builds its classifier here, before the init below: drawing its weights too
        # (and dropping them) keeps seeded initialisations identical to torchvision's
        nn.Linear(self.num_channels, 1000, device=self.conv1.weight.device)
        for m in self.modules():
            # on the meta device (a checkpoint about to be loaded) there is nothing to draw, and
            # normal_ there would import torch._dynamo (~1 s)
            if isinstance(m, nn.Conv2d) and not m.weight.is_meta:
                nn.init.kaiming_normal_(m.weight, mode="fan_out", nonlinearity="relu")

    def _layer(self, planes: int, blocks: int, stride: int = 1, dilate: bool = False) -> nn.Sequential:
        block, norm, previous = self._block, self._norm, self._dilation
        if dilate:
            self._dilation, stride = self._dilation * stride, 1
        out = planes * block.expansion
        downsample = None
        if stride != 1 or self._cin != out:
            downsample = nn.Sequential(conv1x1(self._cin, out, stride), norm(out))
        layers = [block(self._cin, planes, stride, downsample, norm, previous, self._dilation)]
        self._cin = out
        layers += [block(out, planes, 1, None, norm, self._dilation) for _ in range(1, blocks)]
        return nn.Sequential(*layers)

    def forward(self, x: Tensor) -> Tensor:
        x = self.maxpool(self.relu(self.bn1(self.conv1(x))))
        return self.layer4(self.layer3(self.layer2(self.layer1(x))))


__all__ = ["ARCHITECTURES", "BasicBlock", "Bottleneck", "ResNetBody"]
