"""One switch for the fast CPU kernels (core_policy.kernels): config field, environment variable,
CPU only, and a torch without the private aten functions falls back with one warning."""

from __future__ import annotations

import warnings
from typing import Any

import pytest
import torch

from core_policy import critical_points, kernels
from core_policy.config import PolicyConfig, TrainConfig
from core_policy.conv1d import SameConv1d
from core_policy.encoders import PointNetEncoder
from core_policy.kernels import FastKernelModule, set_fast_kernels
from core_policy.policy import MTGPolicy
from core_policy.train import make_train_step
from core_policy.variants import GUIDANCE_VARIANTS

from .conftest import tiny_config
from .test_critical_points import _graph_nodes

pytestmark = pytest.mark.fast

# The two paths differ by float32 summation order only (GEMM vs F.conv1d, critical-point vs
# autograd backward): measured at most 7e-7 in actions and 2e-7 in gradients (of up to 0.4).
LOSS_RTOL, GRAD_ATOL, ACTION_ATOL = 1e-5, 2e-6, 5e-6
TC = TrainConfig(lr=1e-3, warmup_steps=0, epochs=1)


def _batch(cfg: PolicyConfig, b: int = 6) -> dict[str, Any]:
    g = torch.Generator().manual_seed(0)
    n, h = cfg.horizon.n_obs, cfg.horizon.horizon
    obs = {
        "point_cloud": torch.randn(b, n, cfg.n_points, 3, generator=g),  # (B, N, P, 3)
        "state": torch.randn(b, n, cfg.state_dim, generator=g),  # (B, N, D_s)
    }
    return {
        "obs": obs,
        "action": torch.randn(b, h, cfg.action_dim, generator=g),  # (B, H, A)
        "future": torch.randn(b, len(cfg.trend.offsets), 2, 4, generator=g),  # (B, K, 2, 4)
    }


class _Counts:
    """How often each fast path ran (spies on SameConv1d's GEMM and the critical-point pool)."""

    def __init__(self, monkeypatch: pytest.MonkeyPatch) -> None:
        self.gemm = self.critical = 0
        gemm, pool = SameConv1d._gemm, critical_points._CriticalPointPool.apply

        def count_gemm(module: SameConv1d, *args: Any) -> torch.Tensor:
            self.gemm += 1
            return gemm(module, *args)

        def count_pool(*args: Any) -> torch.Tensor:
            self.critical += 1
            return pool(*args)

        monkeypatch.setattr(SameConv1d, "_gemm", count_gemm)
        monkeypatch.setattr(critical_points._CriticalPointPool, "apply", count_pool)


def _fast_modules(policy: torch.nn.Module) -> list[bool]:
    return [m.fast_kernels for m in policy.modules() if isinstance(m, FastKernelModule)]


@pytest.mark.parametrize("variant", ["dp3", "ours"])
def test_fast_and_plain_paths_agree_on_a_training_step_and_sampling(variant: str, monkeypatch):
    cfg = tiny_config(GUIDANCE_VARIANTS[variant])
    torch.manual_seed(0)
    fast = MTGPolicy(cfg)
    plain = MTGPolicy(cfg.model_copy(update={"fast_kernels": False}))
    plain.load_state_dict(fast.state_dict())
    assert all(_fast_modules(fast)) and not any(_fast_modules(plain))
    batch = _batch(cfg)
    counts = _Counts(monkeypatch)
    results = {}
    for name, policy in (("fast", fast), ("plain", plain)):
        before = (counts.gemm, counts.critical)
        obs = {k: v[:2] for k, v in batch["obs"].items()}
        actions = policy.eval().predict_action(obs, generator=torch.Generator().manual_seed(2))
        torch.manual_seed(1)  # the same diffusion noise and timesteps on both paths
        loss = make_train_step(policy.train(), TC)(batch)["loss"]
        grads = [p.grad.clone() for p in policy.parameters()]
        used = (counts.gemm - before[0], counts.critical - before[1])
        results[name] = (loss, grads, actions, used)
    (loss_f, grads_f, act_f, used_f), (loss_p, grads_p, act_p, used_p) = results.values()
    assert used_f[0] > 0 and used_f[1] > 0 and used_p == (0, 0)
    assert loss_f == pytest.approx(loss_p, rel=LOSS_RTOL)
    # The paths differ before the optimizer only, so the gradients are what to compare: AdamW's
    # first update, lr * g / (|g| + eps), turns a rounding difference in a near-zero g into up
    # to lr in the weight.
    for g_f, g_p in zip(grads_f, grads_p, strict=True):
        torch.testing.assert_close(g_f, g_p, atol=GRAD_ATOL, rtol=1e-5)
    torch.testing.assert_close(act_f, act_p, atol=ACTION_ATOL, rtol=0)


def test_fast_kernels_is_keyed_only_when_off() -> None:
    cfg = tiny_config()
    assert "fast_kernels" not in cfg.model_dump(mode="json")  # run keys of every shipped variant
    off = cfg.model_copy(update={"fast_kernels": False}).model_dump(mode="json")
    assert off["fast_kernels"] is False  # other rounding: its own run key
    assert PolicyConfig.model_validate(off).fast_kernels is False


def test_the_environment_variable_switches_everything_to_plain(monkeypatch) -> None:
    monkeypatch.setenv(kernels.ENV_VAR, "0")
    kernels._warn_env_off.cache_clear()
    with pytest.warns(RuntimeWarning, match="plain kernels everywhere"):
        policy = MTGPolicy(tiny_config())
    assert not any(_fast_modules(policy))
    set_fast_kernels(policy, True)  # the environment still wins
    assert not any(_fast_modules(policy))
    counts = _Counts(monkeypatch)
    make_train_step(policy.train(), TC)(_batch(policy.cfg))
    policy.eval().predict_action(_batch(policy.cfg, 1)["obs"])
    assert (counts.gemm, counts.critical) == (0, 0)
    monkeypatch.setenv(kernels.ENV_VAR, "maybe")
    with pytest.raises(ValueError, match=kernels.ENV_VAR):
        kernels.env_allows_fast_kernels()


def test_fast_paths_run_on_cpu_tensors_only(monkeypatch) -> None:
    """On any other device (meta here; CUDA alike) every module is its torch module."""
    counts = _Counts(monkeypatch)
    with torch.device("meta"):
        conv, encoder = SameConv1d(8, 8, 5), PointNetEncoder((16, 32), out_dim=8)
        x, points = torch.randn(2, 8, 4), torch.randn(2, 30, 3)
    assert conv.fast_kernels and not conv.use_fast(x)
    with torch.no_grad():
        assert conv(x).shape == (2, 8, 4)
    assert encoder(points).shape == (2, 8)
    assert (counts.gemm, counts.critical) == (0, 0)
    conv.to_empty(device="cpu")(torch.randn(2, 8, 4))  # the same module on the CPU: the GEMM
    assert counts.gemm == 1


@pytest.fixture
def fresh_private_ops():
    """private_ops() looked up afresh in the test, and again (unpatched) after it."""
    critical_points.private_ops.cache_clear()
    yield
    critical_points.private_ops.cache_clear()


def _missing(name: str) -> Any:
    raise AttributeError(f"'_OpNamespace' 'aten' object has no attribute '{name}'")


def test_a_torch_without_the_private_ops_falls_back_with_one_warning(
    monkeypatch, fresh_private_ops
) -> None:
    monkeypatch.setattr(critical_points, "_lookup", _missing)
    torch.manual_seed(0)
    encoder = PointNetEncoder((16, 32), out_dim=8)
    points = torch.randn(3, 20, 3)
    with pytest.warns(RuntimeWarning, match="falls back to autograd"):
        out = encoder(points)
    assert "_CriticalPointPoolBackward" not in _graph_nodes(out)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no second warning
        again = encoder(points)
        direct = critical_points.mlp_max_pool(points.view(-1, 3), encoder.mlp[:-1], 20)
    plain = encoder.mlp[:-1](points.view(-1, 3)).view(3, 20, -1).amax(dim=1)
    torch.testing.assert_close(direct, plain, rtol=0, atol=0)
    again.sum().backward()
    assert all(p.grad is not None for p in encoder.parameters())


def test_an_op_whose_signature_moved_counts_as_missing(monkeypatch, fresh_private_ops) -> None:
    real = critical_points._lookup

    def moved(name: str) -> Any:
        if name == "native_layer_norm_backward":
            return lambda *args: real(name)(*args[:-1])  # e.g. output_mask dropped
        return real(name)

    monkeypatch.setattr(critical_points, "_lookup", moved)
    with pytest.warns(RuntimeWarning, match="native_layer_norm_backward"):
        assert not critical_points.available()
