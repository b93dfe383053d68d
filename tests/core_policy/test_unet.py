from __future__ import annotations

import copy

import pytest
import torch

from core_policy.config import UNetConfig
from core_policy.conv1d import Downsample1d, SameConv1d, Upsample1d
from core_policy.unet import ConditionalUnet1D, GatedFiLM

pytestmark = pytest.mark.fast

CFG = UNetConfig(down_dims=(16, 32, 64), step_embed_dim=16, n_groups=4)


@pytest.mark.parametrize("injection", ["bottleneck", "all_blocks", "cross_attention"])
def test_injection_branch_is_identity_at_init(injection: str) -> None:
    torch.manual_seed(0)
    with_branch = ConditionalUnet1D(4, 24, CFG, injection=injection, token_dim=8, attn_heads=4)
    plain = ConditionalUnet1D(4, 24, CFG, injection="none")
    missing, unexpected = plain.load_state_dict(with_branch.state_dict(), strict=False)
    assert not missing and unexpected  # the branch's weights are the only extra ones
    x, t = torch.randn(3, 8, 4), torch.tensor([0, 10, 99])
    cond, tokens = torch.randn(3, 24), torch.randn(3, 3, 8)
    torch.testing.assert_close(
        with_branch(x, t, cond, tokens), plain(x, t, cond, tokens), rtol=0, atol=0
    )


def test_gated_film_gate_starts_mostly_closed_and_learns() -> None:
    film = GatedFiLM(cond_dim=5, channels=6, gate_bias=-2.0)
    cond = torch.randn(2, 5)
    gamma = torch.sigmoid(film.gate(cond))
    assert torch.all(gamma < 0.5)
    x = torch.randn(2, 6, 4)
    film(x, cond, torch.zeros(0)).sum().backward()
    assert film.alpha.weight.grad is not None and film.alpha.weight.grad.abs().sum() > 0


def test_unet_keeps_horizon_and_action_shape() -> None:
    unet = ConditionalUnet1D(7, 10, CFG)
    out = unet(torch.randn(2, 16, 7), torch.tensor([1, 2]), torch.randn(2, 10))
    assert out.shape == (2, 16, 7)


@pytest.mark.parametrize("kernel", [1, 3, 5])
@pytest.mark.parametrize("length", [1, 2, 4, 8])
@pytest.mark.parametrize("c_in", [4, 32])
def test_same_conv_equals_conv1d_with_and_without_autograd(kernel: int, length: int, c_in: int):
    """SameConv1d's GEMM paths (sampling; training where it is faster) are nn.Conv1d to within
    fp32 summation order, in outputs and in every gradient."""
    torch.manual_seed(0)
    conv = SameConv1d(c_in, 24, kernel)
    ref = copy.deepcopy(conv)
    ref.forward = lambda v: torch.nn.Conv1d.forward(ref, v)
    _assert_same_function(conv, ref, torch.randn(5, c_in, length))


def _assert_same_function(ours: torch.nn.Module, ref: torch.nn.Module, x: torch.Tensor) -> None:
    """Equal outputs and input / weight / bias gradients (fp32 summation order), and equal
    outputs without autograd; `ref` holds the same parameter values as `ours`."""
    x = x.requires_grad_()
    out, expected = ours(x), ref(x)
    torch.testing.assert_close(out, expected, rtol=1e-5, atol=1e-5)
    g = torch.randn_like(expected)
    grads = torch.autograd.grad(out, (x, ours.weight, ours.bias), g)
    ref_grads = torch.autograd.grad(expected, (x, ref.weight, ref.bias), g)
    for a, b in zip(grads, ref_grads, strict=True):
        torch.testing.assert_close(a, b, rtol=1e-5, atol=1e-5)
    with torch.no_grad():
        torch.testing.assert_close(ours(x), expected, rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize("module", [Downsample1d, Upsample1d])
@pytest.mark.parametrize("length", [1, 2, 4, 8])
def test_resampling_gemms_equal_the_torch_modules(module: type, length: int) -> None:
    """Downsample1d / Upsample1d are nn.Conv1d(c, c, 3, 2, 1) / nn.ConvTranspose1d(c, c, 4, 2, 1)
    with the same state_dict, in outputs and gradients (training GEMM) and without autograd."""
    torch.manual_seed(0)
    ours = module(12)
    ref = (
        torch.nn.Conv1d(12, 12, 3, 2, 1)
        if module is Downsample1d
        else torch.nn.ConvTranspose1d(12, 12, 4, 2, 1)
    )
    ref.load_state_dict(ours.state_dict())
    _assert_same_function(ours, ref, torch.randn(3, 12, length))


def test_each_block_reads_its_own_condition_by_key() -> None:
    """Blocks look their FiLM / gate tensors up by their own key (their module path), so the
    table's order is irrelevant and a missing entry is an error, never a silent shift."""
    torch.manual_seed(0)
    unet = ConditionalUnet1D(4, 24, CFG, injection="all_blocks")
    for p in unet.parameters():  # off the zero-initialised gates, so every block's input counts
        p.data.add_(0.05 * torch.randn_like(p))
    x, t, cond = torch.randn(3, 8, 4), torch.tensor([0, 10, 99]), torch.randn(3, 24)
    table = unet.block_conditions(t, cond)
    modules = dict(unet.named_modules())
    assert list(table) == [m.cond_key for m in unet._conditioned]
    assert all(modules[m.cond_key] is m for m in unet._conditioned)  # unique: module paths
    expected = unet(x, t, cond)
    shuffled = dict(reversed(list(table.items())))
    assert torch.equal(unet(x, None, None, conditions=shuffled), expected)
    del shuffled["mid.1"]
    with pytest.raises(KeyError, match=r"mid\.1"):
        unet(x, None, None, conditions=shuffled)
