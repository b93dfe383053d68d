"""Device and precision correctness of the policy, checked without a GPU.

- ``train.precision``: ``fp32`` (the default) stays out of the config's dump, so run keys
  (ablate.plan.runs.identity hashes ``train.model_dump``) are those of every run keyed before the
  field; ``bf16`` is dumped (its own key) and autocasts the step on the run's device type.
- Every tensor the policy creates follows the model's device: each variant runs its loss, its
  backward and ``predict_action`` with the model and the batch on the ``meta`` device (a real
  non-CPU device every torch build has), where a stray CPU tensor is an error.
- The fast CPU kernels (GEMM convolutions, critical-point backward) are off there, as on CUDA.

What these do not show: CUDA numerics or speed (bench/gpu_check.py, on a GPU).
"""

from __future__ import annotations

from typing import Any

import pytest
import torch
from pydantic import ValidationError

from core_policy.config import PolicyConfig, TrainConfig
from core_policy.kernels import FastKernelModule
from core_policy.policy import MTGPolicy
from core_policy.train import make_train_step
from core_policy.variants import (
    ARCHITECTURE_VARIANTS,
    GUIDANCE_VARIANTS,
    INJECTION_VARIANTS,
    deep_merge,
)

from .conftest import tiny_config

pytestmark = pytest.mark.fast

VARIANTS = {**GUIDANCE_VARIANTS, **INJECTION_VARIANTS, **ARCHITECTURE_VARIANTS}


def _batch(cfg: PolicyConfig, b: int, device: str) -> dict[str, Any]:
    n, h = cfg.horizon.n_obs, cfg.horizon.horizon
    gen = torch.Generator().manual_seed(0)

    def rand(*shape: int) -> torch.Tensor:
        return torch.rand(shape, generator=gen).to(device)

    obs = {
        "point_cloud": rand(b, n, cfg.n_points, 3),
        "state": rand(b, n, cfg.state_dim),
        "task_id": torch.arange(b, device=device) % 2,
    }
    if cfg.encoder.observation == "image":  # (B, N, H, W, 3) uint8 rendered frames
        obs["image"] = (rand(b, n, 32, 32, 3) * 255).to(torch.uint8)
    return {
        "obs": obs,
        "action": rand(b, h, cfg.action_dim) * 2 - 1,
        "future": rand(b, len(cfg.trend.offsets), 2, 4),
    }


def test_precision_default_stays_out_of_the_run_key() -> None:
    default = TrainConfig().model_dump(mode="json", exclude={"num_threads"})
    assert "precision" not in default and default["bf16"] is False
    bf16 = TrainConfig(precision="bf16")
    dumped = bf16.model_dump(mode="json", exclude={"num_threads"})
    assert dumped == {**default, "precision": "bf16"}
    assert TrainConfig.model_validate(dumped) == bf16  # the dump loads back to the same config
    assert TrainConfig.model_validate(default) == TrainConfig()
    assert bf16.autocast_bf16 and TrainConfig(bf16=True).autocast_bf16
    assert not TrainConfig().autocast_bf16
    with pytest.raises(ValidationError, match="precision"):
        TrainConfig(precision="fp16")


@pytest.mark.filterwarnings("ignore:CUDA is not available")
@pytest.mark.parametrize(("device", "kind"), [("cpu", "cpu"), ("cuda", "cuda"), ("cuda:0", "cuda")])
def test_bf16_precision_autocasts_on_the_run_device(device: str, kind: str) -> None:
    step = make_train_step(MTGPolicy(tiny_config()), TrainConfig(precision="bf16"), device=device)
    assert isinstance(step.autocast, torch.autocast)
    assert step.autocast.device == kind and step.autocast.fast_dtype == torch.bfloat16
    fp32 = make_train_step(MTGPolicy(tiny_config()), TrainConfig(), device=device)
    assert not isinstance(fp32.autocast, torch.autocast)


@pytest.mark.parametrize("variant", ["dp3", "ours", "act_trend"])
def test_a_bf16_step_trains_in_fp32_parameters(variant: str) -> None:
    """Autocast by device, on CPU: finite loss, fp32 parameters and gradients, weights move."""
    torch.manual_seed(0)
    cfg = tiny_config({**VARIANTS[variant], "task_embedding": {"n_tasks": 2, "dim": 8}})
    policy = MTGPolicy(cfg)
    step = make_train_step(policy, TrainConfig(precision="bf16", lr=1e-3, warmup_steps=0))
    before = [p.detach().clone() for p in policy.parameters()]
    metrics = step(_batch(cfg, 4, "cpu"))
    assert torch.isfinite(torch.tensor(metrics["loss"]))
    assert all(p.dtype == torch.float32 for p in policy.parameters())
    assert any(not torch.equal(a, p) for a, p in zip(before, policy.parameters(), strict=True))


@pytest.mark.filterwarnings("ignore:.*meta")
@pytest.mark.parametrize("variant", sorted(VARIANTS))
def test_every_variant_keeps_its_tensors_on_the_models_device(variant: str) -> None:
    # Two sampling steps: meta kernels are Python, and each step runs the same code.
    short = {"diffusion": {"inference_steps": 2}, "trend": {"predictor_diffusion_steps": 2}}
    cfg = tiny_config(
        deep_merge({**VARIANTS[variant], "task_embedding": {"n_tasks": 2, "dim": 8}}, short)
    )
    policy = MTGPolicy(cfg).to("meta")
    batch = _batch(cfg, 3, "meta")
    fast = [m for m in policy.modules() if isinstance(m, FastKernelModule)]
    assert fast and all(m.fast_kernels for m in fast)  # switched on, yet not taken off the CPU
    assert not any(m.use_fast(batch["obs"]["point_cloud"]) for m in fast)

    enc = policy.encode(batch["obs"])
    cond = policy.backbone.condition(enc, policy.fuse)
    action = policy.normalizer.normalize("action", batch["action"])
    loss, terms = policy.backbone.training_loss(cond, action)
    loss, future = policy._with_future_loss(loss, enc.z, batch["future"])
    assert {t.device.type for t in (loss, future, *terms.values())} == {"meta"}
    loss.backward()
    grads = [p.grad for p in policy.parameters() if p.grad is not None]
    assert grads and {g.device.type for g in grads} == {"meta"}

    out = policy.eval().predict_action(batch["obs"])
    assert out.device.type == "meta" and out.dtype == torch.float32
    assert out.shape == (3, cfg.horizon.n_action, cfg.action_dim)
