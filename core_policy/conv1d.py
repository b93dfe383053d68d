"""The UNet's 1-D convolutions as GEMMs where that measured faster than oneDNN/THNN on CPU.

Each class subclasses the torch module it replaces (same parameters, state_dict keys, init and
function), so checkpoints and the reference's weights load unchanged. At the UNet's short
lengths (T = 8, 4, 2) a convolution is a small GEMM that the generic kernels wrap in per-call
re-layouts (and, for strided and transposed convolutions at batch 1, a slow reference path).
bench/conv_gemm.py times each shape both ways; tests/core_policy/test_unet.py checks outputs and
gradients against the torch modules.

The GEMMs run only on CPU tensors and only while ``fast_kernels`` is on (core_policy.kernels:
``PolicyConfig.fast_kernels``, ``CORE_POLICY_FAST_KERNELS=0``); they were measured on the CPU
alone, so on CUDA or any other device each module is exactly the torch module it subclasses.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from core_policy.kernels import FastKernelModule


class SameConv1d(nn.Conv1d, FastKernelModule):
    """``nn.Conv1d(c_in, c_out, k, padding=k // 2)`` (odd k): the same parameters, state_dict
    keys and function, computed as one GEMM over unfolded windows where that is faster.

    At the UNet's short lengths (T = 8, 4, 2) a convolution is a small GEMM that THNN/oneDNN
    wrap in per-call re-layouts. Taps that can only reach the zero padding (2T - 1 < k, the T = 2
    bottleneck at k = 5) add exact zeros and are left out (k' = min(k, 2T - 1)).

    - Without autograd (sampling) every call is the GEMM, with the weight kept as a ready
      (C_in * k', C_out) matrix, rebuilt whenever the weight changes (its version counter moves
      on every in-place update: optimizer steps, EMA copies, load_state_dict).
    - With autograd (training) the GEMM, differentiated by autograd, runs where it measured
      faster than F.conv1d's forward + backward (bench/conv_gemm.py: 1x1 convs, T <= 4, and
      inputs under 16 channels); elsewhere (T = 8 with wide inputs) it is F.conv1d unchanged.
    """

    def __init__(self, c_in: int, c_out: int, kernel: int) -> None:
        if kernel % 2 == 0:
            raise ValueError(f"SameConv1d needs an odd kernel, got {kernel}")
        super().__init__(c_in, c_out, kernel, padding=kernel // 2)
        self._packed: dict[int, tuple[tuple[int, int], torch.Tensor]] = {}
        self.init_fast_kernels()

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if not self.use_fast(x) or x.dim() != 3 or torch.compiler.is_compiling():
            return super().forward(x)  # under torch.compile: the compiler's own convolution
        t = x.shape[2]
        if not torch.is_grad_enabled():
            return self._gemm(x, self._packed_weight(t)).contiguous()
        if self.training_gemm(x.shape[1], t):
            return self._gemm(x, self._weight_matrix(t).t())
        return super().forward(x)

    def training_gemm(self, c_in: int, t: int) -> bool:
        """Whether a differentiable GEMM beats F.conv1d at this input (measured on CPU)."""
        return self.kernel_size[0] == 1 or t <= 4 or c_in < 16

    def _taps(self, t: int) -> int:
        """k' = min(k, 2T - 1): the taps that can reach a real frame at length T."""
        return min(self.kernel_size[0], 2 * t - 1)

    def _weight_matrix(self, t: int) -> torch.Tensor:
        """The weight's live taps as a (C_out, C_in * k') matrix (differentiable)."""
        k, keep = self.kernel_size[0], self._taps(t)
        cut = (k - keep) // 2
        return self.weight[:, :, cut : k - cut].reshape(self.out_channels, -1)

    def _packed_weight(self, t: int) -> torch.Tensor:
        """(C_in * k', C_out), contiguous, cached until the weight changes in place."""
        w = self.weight
        key = (w._version, w.data_ptr())
        cached = self._packed.get(t)
        if cached is None or cached[0] != key:
            cached = (key, self._weight_matrix(t).detach().t().contiguous())
            self._packed[t] = cached
        return cached[1]

    def _gemm(self, x: torch.Tensor, w_t: torch.Tensor) -> torch.Tensor:
        """The convolution as unfold + (add)mm: x (B, C_in, T), w_t (C_in * k', C_out)."""
        b, c, t = x.shape
        keep = self._taps(t)
        pad = keep // 2
        cols = F.pad(x, (pad, pad)).unfold(2, keep, 1).transpose(1, 2).reshape(b * t, c * keep)
        out = cols @ w_t if self.bias is None else torch.addmm(self.bias, cols, w_t)
        return out.view(b, t, -1).transpose(1, 2)  # (B, C_out, T)


class Downsample1d(nn.Conv1d, FastKernelModule):
    """``nn.Conv1d(c, c, 3, stride=2, padding=1)`` (T -> ceil(T / 2)); in training, unfold with
    stride 2 + one addmm (forward + backward measured ~2x faster at batch 32), otherwise the
    torch kernel (no faster GEMM at batch 1)."""

    def __init__(self, channels: int) -> None:
        super().__init__(channels, channels, 3, stride=2, padding=1)
        self.init_fast_kernels()

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if not torch.is_grad_enabled() or x.dim() != 3 or not self.use_fast(x):
            return super().forward(x)
        b, c, _ = x.shape
        cols = F.pad(x, (1, 1)).unfold(2, 3, 2)  # (B, C, T_out, 3)
        t_out = cols.shape[2]
        cols = cols.transpose(1, 2).reshape(b * t_out, c * 3)
        w = self.weight.reshape(self.out_channels, c * 3)  # (C_out, C * 3)
        out = torch.addmm(self.bias, cols, w.t())  # (B * T_out, C_out)
        return out.view(b, t_out, -1).transpose(1, 2)  # (B, C_out, T_out)


class Upsample1d(nn.ConvTranspose1d, FastKernelModule):
    """``nn.ConvTranspose1d(c, c, 4, stride=2, padding=1)`` (T -> 2T); in training, one GEMM of
    every input frame with every tap, then each output frame sums its two taps:
    y[2m] = Y[m, 1] + Y[m - 1, 3] and y[2m + 1] = Y[m, 2] + Y[m + 1, 0] (Y[j, k]: frame j's
    tap k; out-of-range frames are zero). Otherwise the torch kernel."""

    def __init__(self, channels: int) -> None:
        super().__init__(channels, channels, 4, stride=2, padding=1)
        self.init_fast_kernels()

    def forward(self, x: torch.Tensor, output_size: list[int] | None = None) -> torch.Tensor:
        fast = self.use_fast(x) and output_size is None
        if not torch.is_grad_enabled() or x.dim() != 3 or not fast:
            return super().forward(x, output_size)
        b, c, t = x.shape
        o = self.out_channels
        w = self.weight.reshape(c, o * 4)  # (C_in, C_out * 4)
        taps = (x.transpose(1, 2).reshape(b * t, c) @ w).view(b, t, o, 4)  # (B, T, C_out, 4)
        even = taps[..., 1] + F.pad(taps[:, :-1, :, 3], (0, 0, 1, 0))  # (B, T, C_out)
        odd = taps[..., 2] + F.pad(taps[:, 1:, :, 0], (0, 0, 0, 1))  # (B, T, C_out)
        out = torch.stack([even, odd], dim=2).view(b, 2 * t, o) + self.bias  # (B, 2T, C_out)
        return out.transpose(1, 2)  # (B, C_out, 2T)
