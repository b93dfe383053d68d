"""The PointNet stack's backward pass on its critical points only (exact, CPU training).

A max-pool passes gradient to one point per (frame, channel): the point holding that channel's
maximum. PointNet calls these a frame's critical points; on the MetaWorld clouds they are about
half of the 128 points (bench/encoder_backward.py prints the fraction). Every other point gets
an exact zero gradient, which its LayerNorm, Linear and ReLU backward map to zero again, so it
contributes nothing to any weight gradient. ``mlp_max_pool`` runs the forward over every point
(the max needs them all) without an autograd graph, keeps each layer's input, pre-norm output
and LayerNorm statistics, and computes the backward from the rows of the critical points
alone: the per-point backward GEMMs shrink by that fraction, and no recomputation is needed.

The gradient is the same as autograd's through ``max(dim).values``: a channel whose maximum is
shared by several points (a duplicated point) passes its gradient to the one ``max`` picks.
tests/core_policy/test_critical_points.py checks values and every parameter gradient against
plain autograd.
"""

from __future__ import annotations

from typing import Any

import torch
import torch.nn.functional as F
from torch import nn


def mlp_max_pool(points: torch.Tensor, layers: nn.Sequential, frame_points: int) -> torch.Tensor:
    """max over each frame's points of ``layers(points)``, (B * P, C_in) -> (B, C_out).

    ``layers``: [Linear, LayerNorm, ReLU] * (L - 1) + [Linear, LayerNorm] (the pre-pool part of
    DP3's PointNet); ``frame_points``: P, the points of one frame (consecutive rows).
    """
    linears = [m for m in layers if isinstance(m, nn.Linear)]
    norms = [m for m in layers if isinstance(m, nn.LayerNorm)]
    params: list[torch.Tensor] = []
    for lin, norm in zip(linears, norms, strict=True):
        params += [lin.weight, lin.bias, norm.weight, norm.bias]
    eps = [norm.eps for norm in norms]
    return _CriticalPointPool.apply(points, frame_points, eps, *params)


def frame_max(per_point: torch.Tensor, frame_points: int) -> tuple[torch.Tensor, torch.Tensor]:
    """(values, indices), each (B, C): the max over each frame's P consecutive rows of
    ``per_point`` (B * P, C), and the row within the frame that holds it.

    The same numbers as ``per_point.view(B, P, C).max(dim=1)``, from torch's channels-last
    max-pool kernel: (B, P, C) is read as a channels-last (B, C, P, 1) image, so the kernel runs
    along contiguous channels (about 4x faster forward, 2x forward + backward on the CPU than a
    max over the strided point dimension; bench/encoder_backward.py's step times include it).
    """
    rows, c = per_point.shape
    image = per_point.view(rows // frame_points, frame_points, 1, c).permute(0, 3, 1, 2)
    values, where = F.adaptive_max_pool2d(image, 1, return_indices=True)  # (B, C, 1, 1) each
    return values.view(-1, c), where.view(-1, c)


def supports(layers: nn.Sequential) -> bool:
    """Whether ``layers`` has the structure mlp_max_pool computes (with biases and affine norms)."""
    kinds = [type(m) for m in layers]
    n = len(kinds) // 3 + 1
    expected = [nn.Linear, nn.LayerNorm, nn.ReLU] * (n - 1) + [nn.Linear, nn.LayerNorm]
    return kinds == expected and all(
        (m.bias is not None if isinstance(m, nn.Linear) else m.elementwise_affine)
        for m in layers
        if isinstance(m, nn.Linear | nn.LayerNorm)
    )


class _CriticalPointPool(torch.autograd.Function):
    @staticmethod
    def forward(ctx: Any, points: torch.Tensor, frame_points: int, eps: list[float], *params):
        h = points  # (R, C_0), R = B * P
        inputs, pre, stats = [], [], []
        n_layers = len(eps)
        for i in range(n_layers):
            weight, bias, ln_w, ln_b = params[4 * i : 4 * i + 4]
            a = torch.addmm(bias, h, weight.t())  # (R, C_i), before the LayerNorm
            y, mean, rstd = torch.ops.aten.native_layer_norm(a, [a.shape[1]], ln_w, ln_b, eps[i])
            inputs.append(h)
            pre.append(a)
            stats += [mean, rstd]  # (R, 1) each
            h = y.relu() if i < n_layers - 1 else y
        pooled, where = frame_max(h, frame_points)  # (B, C) each
        ctx.frame_points, ctx.n_layers = frame_points, n_layers
        ctx.save_for_backward(where, *inputs, *pre, *stats, *params)
        return pooled

    @staticmethod
    def backward(ctx: Any, grad: torch.Tensor):
        n, p = ctx.n_layers, ctx.frame_points
        where, *saved = ctx.saved_tensors
        inputs, pre, stats, params = (
            saved[:n],
            saved[n : 2 * n],
            saved[2 * n : 4 * n],
            saved[4 * n :],
        )
        b, c = where.shape
        # The critical points: each (frame, channel)'s arg max, as rows of the (R, C) matrices.
        flat = where + torch.arange(b, device=where.device).unsqueeze(1) * p  # (B, C)
        rows, slot = torch.unique(flat, return_inverse=True)  # (n_a,), (B, C) index into rows
        g = grad.new_zeros(len(rows), c)  # (n_a, C_L); each (slot, channel) pair occurs once
        g[slot, torch.arange(c, device=grad.device).expand(b, c)] = grad
        grads: list[torch.Tensor | None] = [None] * (4 * n)
        grad_points = None
        for i in reversed(range(n)):
            weight, _, ln_w, ln_b = params[4 * i : 4 * i + 4]
            a = pre[i].index_select(0, rows)  # (n_a, C_i)
            mean, rstd = stats[2 * i].index_select(0, rows), stats[2 * i + 1].index_select(0, rows)
            g_a, g_lnw, g_lnb = torch.ops.aten.native_layer_norm_backward(
                g, a, [a.shape[1]], mean, rstd, ln_w, ln_b, [True, True, True]
            )
            x = inputs[i].index_select(0, rows)  # (n_a, C_{i-1}): this layer's input there
            grads[4 * i : 4 * i + 4] = [g_a.t() @ x, g_a.sum(dim=0), g_lnw, g_lnb]
            if i > 0:
                g = torch.ops.aten.threshold_backward(g_a @ weight, x, 0.0)  # the ReLU that made x
            elif ctx.needs_input_grad[0]:
                grad_points = torch.zeros_like(inputs[0]).index_copy_(0, rows, g_a @ weight)
        return grad_points, None, None, *grads
