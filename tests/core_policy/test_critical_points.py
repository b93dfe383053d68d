"""The critical-point backward of the PointNet gives autograd's values and gradients."""

from __future__ import annotations

import copy

import pytest
import torch
from torch import nn

from core_policy.critical_points import frame_max, mlp_max_pool, supports
from core_policy.encoders import PointNetEncoder

pytestmark = pytest.mark.fast


def _grads(encoder: PointNetEncoder, points: torch.Tensor, critical: bool) -> tuple:
    encoder = copy.deepcopy(encoder)
    encoder.critical_backward = critical
    points = points.detach().clone().requires_grad_(points.requires_grad)
    out = encoder(points)  # (B, out_dim)
    weights = torch.linspace(-1.0, 2.0, out.shape[1])
    (out * weights).sum().backward()
    grads = {name: p.grad for name, p in encoder.named_parameters()}
    return out.detach(), grads, points.grad


def _assert_same(encoder: PointNetEncoder, points: torch.Tensor) -> None:
    out_plain, grads_plain, pts_plain = _grads(encoder, points, critical=False)
    out_fast, grads_fast, pts_fast = _grads(encoder, points, critical=True)
    torch.testing.assert_close(out_fast, out_plain, rtol=0, atol=0)  # same forward arithmetic
    assert grads_fast.keys() == grads_plain.keys()
    for name, grad in grads_plain.items():
        torch.testing.assert_close(grads_fast[name], grad, rtol=1e-5, atol=1e-6, msg=name)
    if pts_plain is not None:
        torch.testing.assert_close(pts_fast, pts_plain, rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize("hidden", [(16,), (16, 32), (8, 16, 32)])
def test_gradients_equal_autograd(hidden: tuple[int, ...]) -> None:
    torch.manual_seed(0)
    encoder = PointNetEncoder(hidden, out_dim=12)
    _assert_same(encoder, torch.randn(6, 40, 3))


def test_gradients_equal_autograd_with_duplicated_points_and_input_grad() -> None:
    """Ties (a cloud padded by repeating points) and a gradient w.r.t. the points themselves."""
    torch.manual_seed(1)
    encoder = PointNetEncoder((16, 32), out_dim=8)
    points = torch.randn(4, 10, 3).repeat(1, 3, 1)  # every point three times
    _assert_same(encoder, points)
    _assert_same(encoder, torch.randn(3, 20, 3).requires_grad_())


def test_backward_touches_only_the_critical_points() -> None:
    """A point that is no channel's maximum gets no gradient, and moving it changes nothing."""
    torch.manual_seed(2)
    layers = PointNetEncoder((8, 16), out_dim=4).mlp[:-1]
    points = torch.randn(2 * 50, 3, requires_grad=True)
    mlp_max_pool(points, layers, 50).sum().backward()
    with torch.no_grad():
        winners = layers(points).view(2, 50, -1).max(dim=1).indices  # (2, 16)
    critical = {int(i) + 50 * b for b in range(2) for i in winners[b]}
    touched = {int(r) for r in points.grad.abs().sum(dim=1).nonzero()}
    assert touched == critical and len(critical) < 100


def test_used_only_where_it_applies() -> None:
    encoder = PointNetEncoder((16, 32), out_dim=8)
    points = torch.randn(2, 30, 3)
    assert "_CriticalPointPoolBackward" in _graph_nodes(encoder(points))
    with torch.no_grad():
        assert encoder(points).grad_fn is None
    with torch.autocast("cpu", dtype=torch.bfloat16):
        assert "_CriticalPointPoolBackward" not in _graph_nodes(encoder(points))
    encoder.critical_backward = False
    assert "_CriticalPointPoolBackward" not in _graph_nodes(encoder(points))
    assert not supports(nn.Sequential(nn.Linear(3, 4), nn.ReLU(), nn.Linear(4, 4)))
    assert not supports(nn.Sequential(nn.Linear(3, 4, bias=False), nn.LayerNorm(4)))
    assert supports(nn.Sequential(nn.Linear(3, 4), nn.LayerNorm(4)))


def _graph_nodes(out: torch.Tensor) -> set[str]:
    """The type names of every autograd node behind ``out``."""
    seen, stack = {}, [out.grad_fn]
    while stack:
        node = stack.pop()
        if node is None or id(node) in seen:
            continue
        seen[id(node)] = type(node).__name__
        stack += [nxt for nxt, _ in node.next_functions]
    return set(seen.values())


def test_frame_max_is_torch_max_over_each_frame() -> None:
    torch.manual_seed(3)
    per_point = torch.randn(5 * 33, 7)  # 5 frames of 33 points, 7 channels
    values, where = frame_max(per_point, 33)
    expected = per_point.view(5, 33, 7).max(dim=1)
    assert torch.equal(values, expected.values) and torch.equal(where, expected.indices)
    tied = per_point.view(5, 33, 7).repeat(1, 2, 1).reshape(-1, 7)  # every row twice
    values, where = frame_max(tied, 66)
    assert torch.equal(values, tied.view(5, 66, 7).amax(dim=1))
    assert torch.equal(tied.view(5, 66, 7).gather(1, where.unsqueeze(1)).squeeze(1), values)
