"""Diffusion Policy's image encoder (Chi et al., 2023), for the 2-D image baseline ``dp``.

DP's encoder is a ResNet-18 trained from scratch with two changes: every BatchNorm is a
GroupNorm (channels / 16 groups; BatchNorm's running statistics fight the EMA of the weights)
and the global average pool is a spatial softmax (robomimic's: each of K keypoint maps gives its
expected (x, y) image position), followed by a linear layer. Here the stage widths are
``width x (1, 2, 4, 8)``: DP's 64 gives the original 11.2 M-parameter trunk; the CPU-scale default
of 16 gives 0.7 M at 1/16 of the FLOPs, at 84 x 84 pixels (docs/code.md measures both).

Written here rather than taken from torchvision (whose ``resnet18(norm_layer=...)`` would do):
each torchvision wheel is a compiled build tied to one torch release (0.29 requires torch >= 2.14),
a second binary to keep in step with the pinned CPU torch for some 40 lines of network.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn


def _norm(channels: int) -> nn.GroupNorm:
    """DP's GroupNorm: channels / 16 groups; for a width that 16 does not divide, the largest
    group count at or below that which divides the channels (GroupNorm requires it)."""
    groups = max(1, channels // 16)
    while channels % groups:
        groups -= 1
    return nn.GroupNorm(groups, channels)


class BasicBlock(nn.Module):
    """ResNet's two 3x3 convolutions with a residual (a 1x1 projection where the shape changes)."""

    def __init__(self, c_in: int, c_out: int, stride: int) -> None:
        super().__init__()
        self.conv1 = nn.Conv2d(c_in, c_out, 3, stride, 1, bias=False)
        self.norm1 = _norm(c_out)
        self.conv2 = nn.Conv2d(c_out, c_out, 3, 1, 1, bias=False)
        self.norm2 = _norm(c_out)
        self.skip: nn.Module = nn.Identity()
        if stride != 1 or c_in != c_out:
            self.skip = nn.Sequential(nn.Conv2d(c_in, c_out, 1, stride, bias=False), _norm(c_out))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = F.relu(self.norm1(self.conv1(x)))
        return F.relu(self.norm2(self.conv2(y)) + self.skip(x))


class SpatialSoftmax(nn.Module):
    """(B, C, H, W) features -> (B, 2K): the expected (x, y) in [-1, 1] of K keypoint maps."""

    def __init__(self, channels: int, keypoints: int) -> None:
        super().__init__()
        self.keypoints = nn.Conv2d(channels, keypoints, 1)

    def forward(self, features: torch.Tensor) -> torch.Tensor:
        maps = self.keypoints(features)  # (B, K, H, W)
        b, k, h, w = maps.shape
        attention = torch.softmax(maps.flatten(2), dim=-1)  # (B, K, H*W)
        ys = torch.linspace(-1.0, 1.0, h, device=maps.device, dtype=maps.dtype)
        xs = torch.linspace(-1.0, 1.0, w, device=maps.device, dtype=maps.dtype)
        grid_y, grid_x = torch.meshgrid(ys, xs, indexing="ij")  # (H, W) each
        expected_x = (attention * grid_x.reshape(1, 1, -1)).sum(-1)  # (B, K)
        expected_y = (attention * grid_y.reshape(1, 1, -1)).sum(-1)  # (B, K)
        return torch.stack([expected_x, expected_y], dim=-1).reshape(b, 2 * k)


class ImageEncoder(nn.Module):
    """(B, H, W, 3) uint8 frames -> (B, out_dim) features: ResNet-18 (GroupNorm) trunk, spatial
    softmax, linear."""

    def __init__(self, width: int, keypoints: int, out_dim: int) -> None:
        super().__init__()
        widths = [width, 2 * width, 4 * width, 8 * width]
        self.stem = nn.Sequential(
            nn.Conv2d(3, width, 7, 2, 3, bias=False), _norm(width), nn.ReLU(), nn.MaxPool2d(3, 2, 1)
        )
        stages: list[nn.Module] = []
        c_in = width
        for i, c_out in enumerate(widths):
            stride = 1 if i == 0 else 2
            stages += [BasicBlock(c_in, c_out, stride), BasicBlock(c_out, c_out, 1)]
            c_in = c_out
        self.stages = nn.Sequential(*stages)
        self.pool = SpatialSoftmax(c_in, keypoints)
        self.project = nn.Linear(2 * keypoints, out_dim)

    def forward(self, image: torch.Tensor) -> torch.Tensor:
        # image: (B, H, W, 3) uint8 -> channels-first floats in [-1, 1]
        x = image.permute(0, 3, 1, 2).float().div(127.5).sub(1.0)  # (B, 3, H, W)
        return self.project(self.pool(self.stages(self.stem(x))))  # (B, out_dim)
