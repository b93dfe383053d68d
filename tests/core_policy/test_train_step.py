"""The optimised training step and sampler compute what the plain code computed.

The plain reference path is the code before the speed work, written out here: PointNet as
project(amax(mlp(points))) on (B, P, C) tensors, torch's default AdamW, diffusers' EMAModel
without foreach, a DDIM loop that calls the UNet with (timestep, condition) every step, and
nn.Conv1d's own forward. Differences allowed: float32 rounding from reordered sums (fused AdamW
kernel, 2-D matmuls, batched FiLM projections, GEMM convolutions), stated as tolerances below.
"""

from __future__ import annotations

import copy
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch
from diffusers.optimization import get_cosine_schedule_with_warmup
from diffusers.training_utils import EMAModel

from core_policy.backbones import make_scheduler
from core_policy.config import TrainConfig
from core_policy.conv1d import Downsample1d, SameConv1d, Upsample1d
from core_policy.data import ReplayBuffer
from core_policy.encoders import PointNetEncoder
from core_policy.policy import MTGPolicy
from core_policy.streams import StepDraws
from core_policy.train import build_sampler, fit_policy, make_train_step
from core_policy.variants import GUIDANCE_VARIANTS, INJECTION_VARIANTS

from .conftest import tiny_config

LOSS_RTOL = 1e-4  # relative, per step, over 5 steps
WEIGHT_ATOL = 1e-5  # absolute, live and EMA weights after 5 steps (lr 1e-3)
ACTION_ATOL = 1e-5  # absolute, sampled actions (env units; the synthetic data spans ~[-1, 1])
VARIANTS = {**GUIDANCE_VARIANTS, **INJECTION_VARIANTS}
TC = TrainConfig(lr=1e-3, warmup_steps=2, epochs=1)


def _plain_pointnet(self: PointNetEncoder, points: torch.Tensor) -> torch.Tensor:
    return self.project(self.mlp(points).amax(dim=1))


def _batches(buffer_path: Path, cfg, n: int = 5) -> list[dict]:
    sampler = build_sampler(cfg, TC, ReplayBuffer.load(buffer_path))
    rng = np.random.default_rng(0)
    return [sampler.batch(rng.choice(len(sampler), 8, replace=False)) for _ in range(n)]


def plain_step(policy: torch.nn.Module, tc: Any) -> tuple[Any, EMAModel]:
    """The plain path the optimised step must match (what train() did per step before
    make_train_step): per-parameter AdamW, cosine warmup, diffusers' EMAModel. Also the
    'before' of bench/policy_before_after.py. step(batch) -> loss."""
    opt = torch.optim.AdamW(
        policy.parameters(), lr=tc.lr, betas=tc.betas, weight_decay=tc.weight_decay
    )
    sched = get_cosine_schedule_with_warmup(opt, tc.warmup_steps, tc.epochs * 1000)
    ema = EMAModel(
        policy.parameters(),
        decay=tc.ema_max,
        min_decay=0.0,
        use_ema_warmup=True,
        inv_gamma=1.0,
        power=tc.ema_power,
    )

    def step(batch: dict[str, Any]) -> float:
        # The same keyed draws a TrainStep takes at this step (core_policy.streams).
        loss, _ = policy.compute_loss(batch, StepDraws(tc.seed, sched.last_epoch))
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        sched.step()
        ema.step(policy.parameters())
        return float(loss.detach())

    return step, ema


def _plain_train(policy: MTGPolicy, batches: list[dict]) -> tuple[list[float], EMAModel]:
    step, ema = plain_step(policy, TC)
    return [step(batch) for batch in batches], ema


def _assert_sampling_matches_plain(policy, obs: dict, noise: torch.Tensor, monkeypatch) -> None:
    """The optimised sampler and the plain one (old PointNet, nn.Conv1d) give the same actions."""
    fast = policy.predict_action(obs, noise=noise)
    with monkeypatch.context() as m:
        m.setattr(PointNetEncoder, "forward", _plain_pointnet)
        m.setattr(SameConv1d, "forward", torch.nn.Conv1d.forward)
        plain = _plain_predict(policy, obs, noise)
    torch.testing.assert_close(fast, plain, atol=ACTION_ATOL, rtol=0)


@pytest.mark.parametrize("variant", ["dp3", "ours"])
def test_train_step_matches_plain_path(
    variant: str, synthetic_zarr: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    cfg = tiny_config(VARIANTS[variant])
    fast = fit_policy(cfg, ReplayBuffer.load(synthetic_zarr)).train()
    plain = copy.deepcopy(fast)
    batches = _batches(synthetic_zarr, cfg)

    torch.manual_seed(0)  # the noise and timesteps compute_loss draws
    step = make_train_step(fast, TC)
    fast_losses = [step(b)["loss"] for b in batches]

    torch.manual_seed(0)
    with monkeypatch.context() as m:
        m.setattr(PointNetEncoder, "forward", _plain_pointnet)
        m.setattr(SameConv1d, "forward", torch.nn.Conv1d.forward)  # F.conv1d, not the GEMM
        m.setattr(Downsample1d, "forward", torch.nn.Conv1d.forward)
        m.setattr(Upsample1d, "forward", torch.nn.ConvTranspose1d.forward)
        plain_losses, plain_ema = _plain_train(plain, batches)

    np.testing.assert_allclose(fast_losses, plain_losses, rtol=LOSS_RTOL)
    for p, q in zip(fast.parameters(), plain.parameters(), strict=True):
        torch.testing.assert_close(p, q, atol=WEIGHT_ATOL, rtol=0)
    assert step.ema is not None
    for p, q in zip(step.ema.shadow_params, plain_ema.shadow_params, strict=True):
        torch.testing.assert_close(p, q, atol=WEIGHT_ATOL, rtol=0)
    assert step.lr_scheduler.get_last_lr() == pytest.approx([TC.lr * 0.9999975], rel=1e-3)


def _plain_predict(policy: MTGPolicy, obs: dict, noise: torch.Tensor) -> torch.Tensor:
    """The previous predict_action: the UNet gets (timestep, condition) at every step."""
    with torch.no_grad():
        assert policy.unet is not None
        cond, tokens = policy.unet.condition(policy.encode(obs), policy.fuse)
        scheduler = make_scheduler(policy.cfg)
        scheduler.set_timesteps(policy.cfg.diffusion.inference_steps)
        x = noise.clone()
        for t in scheduler.timesteps:
            tt = torch.full((len(cond),), int(t), dtype=torch.long)
            x = scheduler.step(policy.unet(x, tt, cond, tokens), t, x).prev_sample
        h = policy.cfg.horizon
        actions = policy.normalizer.unnormalize("action", x)
        return actions[:, h.n_obs - 1 : h.n_obs - 1 + h.n_action]


@pytest.mark.parametrize("variant", ["dp3", "ours", "all_blocks", "cross_attention"])
def test_predict_action_matches_plain_path(
    variant: str, synthetic_zarr: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    cfg = tiny_config(VARIANTS[variant])
    policy = fit_policy(cfg, ReplayBuffer.load(synthetic_zarr))
    torch.manual_seed(1)
    for p in policy.parameters():  # move off the zero-initialised gates so every branch acts
        p.data.add_(0.05 * torch.randn_like(p))
    policy.eval()
    obs = _batches(synthetic_zarr, cfg, 1)[0]["obs"]
    obs = {k: v[:3] for k, v in obs.items()}
    noise = torch.randn(
        3, cfg.horizon.horizon, cfg.action_dim, generator=torch.Generator().manual_seed(7)
    )
    _assert_sampling_matches_plain(policy, obs, noise, monkeypatch)
    # weights changed in place (optimizer step, EMA copy): the sampler's packed conv weights follow
    with torch.no_grad():
        for p in policy.parameters():
            p.mul_(0.9)
    _assert_sampling_matches_plain(policy, obs, noise, monkeypatch)
    # the same seed gives the same sample on the optimised path (batch 1, via generator)
    one = {k: v[:1] for k, v in obs.items()}
    a = policy.predict_action(one, generator=torch.Generator().manual_seed(3))
    b = policy.predict_action(one, generator=torch.Generator().manual_seed(3))
    assert torch.equal(a, b)
