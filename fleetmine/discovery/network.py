"""Embedding networks: a small stride-2 CNN (CPU default) and a ResNet-18 backbone (for GPUs).

Both map (B, 3, S, S) float crops (normalised with the checkpoint's mean / std) to (B, dim)
embeddings. ``small``: 4 conv-BN-ReLU-pool blocks (32-64-128-256 channels, stride-2 stem),
global average pooling and a linear 128-d head; ~0.4 M parameters, ~650 crops/s training at
64 px on 2 CPU cores (research/discovery.md 3.1). ``resnet18``: torchvision's topology, no
pretrained weights (none can be downloaded), an FC1024-BN-ReLU-FC(dim) head.
"""

from __future__ import annotations

from torch import nn

__all__ = ["BACKBONES", "build_network"]

BACKBONES = ("small", "resnet18")


def _small(dim: int) -> nn.Module:
    def block(cin: int, cout: int, stride: int = 1) -> list[nn.Module]:
        return [nn.Conv2d(cin, cout, 3, stride=stride, padding=1, bias=False), nn.BatchNorm2d(cout),
                nn.ReLU(inplace=True), nn.MaxPool2d(2)]

    return nn.Sequential(*block(3, 32, 2), *block(32, 64), *block(64, 128), *block(128, 256),
                         nn.AdaptiveAvgPool2d(1), nn.Flatten(), nn.Linear(256, dim))


def _resnet18(dim: int) -> nn.Module:
    from torchvision.models import resnet18

    net = resnet18(weights=None)
    net.fc = nn.Sequential(nn.Linear(512, 1024), nn.BatchNorm1d(1024), nn.ReLU(inplace=True), nn.Linear(1024, dim))
    return net


def build_network(backbone: str = "small", dim: int = 128) -> nn.Module:
    """The embedding network ``backbone`` (one of BACKBONES) with a ``dim``-d head."""
    if backbone == "small":
        return _small(dim)
    if backbone == "resnet18":
        return _resnet18(dim)
    raise ValueError(f"unknown backbone {backbone!r}; choose one of {', '.join(BACKBONES)}")
