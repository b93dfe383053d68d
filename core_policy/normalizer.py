"""Per-channel limits normalization to [-1, 1] (DP3's LinearNormalizer in "limits" mode).

Fit once on the training data; the limits are buffers, so they travel with the policy's
state_dict into checkpoints and to evaluation workers.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from torch import nn

from core_policy.envs.replay_zarr import frame_blocks

_RANGE_EPS = 1e-4


class LimitsNormalizer(nn.Module):
    """Maps each channel's [min, max] seen in training to [-1, 1]: y = x * scale + offset."""

    def __init__(self, channels: dict[str, int]) -> None:
        super().__init__()
        self.keys = tuple(channels)
        for key, dim in channels.items():
            self.register_buffer(f"{key}_scale", torch.ones(dim))
            self.register_buffer(f"{key}_offset", torch.zeros(dim))

    def fit(self, data: dict[str, Any]) -> LimitsNormalizer:
        """data[key]: array (..., C), in memory, memory-mapped or zarr; limits are taken over
        every leading axis, streamed block by block (no whole-array copy: min and max are exact
        in the data's own dtype, so widening to float64 afterwards gives the same limits)."""
        for key in self.keys:
            lo, hi = _limits(data[key])
            span = hi - lo
            flat = span < _RANGE_EPS
            span[flat] = 2.0  # a constant channel maps to [-1, ...] instead of dividing by ~0
            scale = 2.0 / span
            offset = -1.0 - lo * scale
            getattr(self, f"{key}_scale").copy_(torch.as_tensor(scale, dtype=torch.float32))
            getattr(self, f"{key}_offset").copy_(torch.as_tensor(offset, dtype=torch.float32))
        return self

    def normalize(self, key: str, x: torch.Tensor) -> torch.Tensor:
        return x * getattr(self, f"{key}_scale") + getattr(self, f"{key}_offset")

    def unnormalize(self, key: str, y: torch.Tensor) -> torch.Tensor:
        return (y - getattr(self, f"{key}_offset")) / getattr(self, f"{key}_scale")


def _limits(arr: Any) -> tuple[np.ndarray, np.ndarray]:
    """Per-channel (min, max) over every leading axis of `arr` (..., C), as float64 (C,)."""
    lo = hi = None
    for block in frame_blocks(arr):
        x = block.reshape(-1, block.shape[-1])  # (rows, C)
        if x.shape[0] == 0:
            continue
        b_lo, b_hi = x.min(axis=0), x.max(axis=0)
        lo = b_lo if lo is None else np.minimum(lo, b_lo)
        hi = b_hi if hi is None else np.maximum(hi, b_hi)
    if lo is None or hi is None:
        raise ValueError("cannot fit normalizer limits on an empty array")
    return lo.astype(np.float64), hi.astype(np.float64)
