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

The forward keeps the LayerNorm statistics and the backward reuses them through private
``torch.ops.aten`` functions (native_layer_norm, native_layer_norm_backward,
threshold_backward), which a torch release may rename or re-sign. ``private_ops`` looks them up
and runs each once on a tiny input, once per process; if any is missing or fails, it warns once
and returns None, and the PointNet takes autograd's plain path (so does ``mlp_max_pool``).
"""

from __future__ import annotations

import functools
import warnings
from types import SimpleNamespace
from typing import Any

import torch
import torch.nn.functional as F
from torch import nn

PRIVATE_OPS = ("native_layer_norm", "native_layer_norm_backward", "threshold_backward")


def _lookup(name: str) -> Any:
    """``torch.ops.aten.<name>``; raises (AttributeError, RuntimeError) where torch lacks it."""
    return getattr(torch.ops.aten, name)


def _probe(ops: SimpleNamespace) -> None:
    """Each op called as the backward calls it, on a (2, 3) input; raises if a signature moved.

    Deterministic inputs: the probe may run in the middle of a training step and must not
    draw from the RNG."""
    a = torch.linspace(-1.0, 1.0, 6).view(2, 3)
    w, b = torch.ones(3), torch.zeros(3)
    y, mean, rstd = ops.native_layer_norm(a, [3], w, b, 1e-5)
    g_a, g_w, g_b = ops.native_layer_norm_backward(
        torch.ones_like(y), a, [3], mean, rstd, w, b, [True, True, True]
    )
    g = ops.threshold_backward(g_a, a, 0.0)
    if not (y.shape == g_a.shape == g.shape == a.shape and g_w.shape == g_b.shape == w.shape):
        raise RuntimeError("unexpected output shapes")


@functools.cache
def private_ops() -> SimpleNamespace | None:
    """The private aten functions the backward needs, or None (one warning) where this torch
    lacks one or it no longer behaves as called here."""
    try:
        ops = SimpleNamespace(**{name: _lookup(name) for name in PRIVATE_OPS})
        _probe(ops)
    except Exception as err:  # any failure means the same thing: do not use them
        warnings.warn(
            f"core_policy.critical_points: torch {torch.__version__} has no usable "
            f"torch.ops.aten {'/'.join(PRIVATE_OPS)} ({type(err).__name__}: {err}); the PointNet "
            "backward falls back to autograd's plain path (same gradients, slower)",
            RuntimeWarning,
            stacklevel=2,
        )
        return None
    return ops


def available() -> bool:
    """Whether the critical-point backward can run with this torch."""
    return private_ops() is not None


def mlp_max_pool(points: torch.Tensor, layers: nn.Sequential, frame_points: int) -> torch.Tensor:
    """max over each frame's points of ``layers(points)``, (B * P, C_in) -> (B, C_out).

    ``layers``: [Linear, LayerNorm, ReLU] * (L - 1) + [Linear, LayerNorm] (the pre-pool part of
    DP3's PointNet); ``frame_points``: P, the points of one frame (consecutive rows). Without
    the private ops (``available()``) it is autograd's plain path through ``layers``.
    """
    if not available():
        return frame_max(layers(points), frame_points)[0]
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
        ops = private_ops()
        assert ops is not None  # mlp_max_pool checked
        for i in range(n_layers):
            weight, bias, ln_w, ln_b = params[4 * i : 4 * i + 4]
            a = torch.addmm(bias, h, weight.t())  # (R, C_i), before the LayerNorm
            y, mean, rstd = ops.native_layer_norm(a, [a.shape[1]], ln_w, ln_b, eps[i])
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
        ops = private_ops()
        assert ops is not None  # forward ran with them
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
            g_a, g_lnw, g_lnb = ops.native_layer_norm_backward(
                g, a, [a.shape[1]], mean, rstd, ln_w, ln_b, [True, True, True]
            )
            x = inputs[i].index_select(0, rows)  # (n_a, C_{i-1}): this layer's input there
            grads[4 * i : 4 * i + 4] = [g_a.t() @ x, g_a.sum(dim=0), g_lnw, g_lnb]
            if i > 0:
                g = ops.threshold_backward(g_a @ weight, x, 0.0)  # the ReLU that made x
            elif ctx.needs_input_grad[0]:
                grad_points = torch.zeros_like(inputs[0]).index_copy_(0, rows, g_a @ weight)
        return grad_points, None, None, *grads
