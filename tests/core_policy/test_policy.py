from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from core_policy.config import PolicyConfig, TrainConfig
from core_policy.data import ReplayBuffer
from core_policy.params import param_counts, variant_table
from core_policy.policy import MTGPolicy
from core_policy.train import build_sampler, fit_policy
from core_policy.variants import GUIDANCE_VARIANTS, INJECTION_VARIANTS, preset

from .conftest import tiny_config

ALL_VARIANTS = {**GUIDANCE_VARIANTS, **INJECTION_VARIANTS}


def _batch(buffer_path: Path, cfg, n: int = 8) -> dict:
    buffer = ReplayBuffer.load(buffer_path)
    sampler = build_sampler(cfg, TrainConfig(), buffer)
    return sampler.batch(np.arange(n))


@pytest.mark.fast
@pytest.mark.parametrize("variant", sorted(ALL_VARIANTS))
def test_shapes_through_every_variant(variant: str, synthetic_zarr: Path) -> None:
    cfg = tiny_config(ALL_VARIANTS[variant])
    policy = fit_policy(cfg, ReplayBuffer.load(synthetic_zarr))
    loss, metrics = policy.compute_loss(_batch(synthetic_zarr, cfg))
    assert loss.ndim == 0 and torch.isfinite(loss)
    assert {"loss", "loss_diff", "loss_future"} <= set(metrics)
    if variant == "dp3":
        assert metrics["loss_future"] == 0.0
    obs = _batch(synthetic_zarr, cfg, 2)["obs"]
    actions = policy.eval().predict_action(obs)
    assert actions.shape == (2, cfg.horizon.n_action, cfg.action_dim)


@pytest.mark.parametrize(
    "variant",
    [pytest.param(v, marks=pytest.mark.fast) if v in ("dp3", "ours") else v
     for v in sorted(ALL_VARIANTS)],
)  # fmt: skip
def test_loss_decreases_on_tiny_dataset(variant: str, synthetic_zarr: Path) -> None:
    torch.manual_seed(0)
    cfg = tiny_config(ALL_VARIANTS[variant])
    policy = fit_policy(cfg, ReplayBuffer.load(synthetic_zarr))
    batch = _batch(synthetic_zarr, cfg, 32)
    opt = torch.optim.AdamW(policy.parameters(), lr=3e-3)
    losses = []
    for _ in range(40):
        loss, _ = policy.compute_loss(batch)
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(float(loss.detach()))
    assert np.mean(losses[-5:]) < 0.6 * np.mean(losses[:5]), losses


@pytest.mark.fast
def test_decoded_targets_are_never_used_at_inference(synthetic_zarr: Path) -> None:
    cfg = tiny_config()
    policy = fit_policy(cfg, ReplayBuffer.load(synthetic_zarr)).eval()
    assert policy.trend is not None

    def forbid(*_args: object) -> None:
        raise AssertionError("G_omega ran during predict_action")

    policy.trend.head.register_forward_pre_hook(forbid)
    policy.trend.head.linear.register_forward_pre_hook(forbid)
    obs = _batch(synthetic_zarr, cfg, 2)["obs"]
    assert policy.predict_action(obs).shape == (2, 6, 4)


@pytest.mark.fast
def test_predict_action_is_deterministic_with_generator(synthetic_zarr: Path) -> None:
    cfg = tiny_config()
    policy = fit_policy(cfg, ReplayBuffer.load(synthetic_zarr)).eval()
    obs = _batch(synthetic_zarr, cfg, 2)["obs"]
    a = policy.predict_action(obs, generator=torch.Generator().manual_seed(3))
    b = policy.predict_action(obs, generator=torch.Generator().manual_seed(3))
    torch.testing.assert_close(a, b)


@pytest.mark.fast
def test_parameter_matched_variants() -> None:
    for name in ("cpu_small", "robotwin_mixed"):
        ours = param_counts(preset(name))["total"]
        assert param_counts(preset(name, GUIDANCE_VARIANTS["no_future_loss"]))["total"] == ours
        assert param_counts(preset(name, GUIDANCE_VARIANTS["no_input_norm"]))["total"] == ours
        diff = param_counts(preset(name, GUIDANCE_VARIANTS["diffusion_predictor"]))["total"]
        assert abs(diff - ours) / ours < 0.001


def _predictor_params(cfg: PolicyConfig) -> tuple[int, int]:
    """(F_phi + head) parameters and the denoiser's hidden width or 0 for the MLP head."""
    trend = MTGPolicy(cfg).trend
    own = sum(p.numel() for m in (trend.f_phi, trend.head) for p in m.parameters())
    width = trend.head.net[0].out_features if hasattr(trend.head, "net") else 0
    return own, width


@pytest.mark.fast
def test_diffusion_predictor_is_matched_as_a_whole_predictor() -> None:
    """The paper replaces the default MLP trend predictor (F_phi + G_omega): the diffusion one is
    matched as a whole, within a unit of width, and its denoiser is not a 20-unit sliver."""
    for n_tasks in (0, 6):  # per task, and mixed (task-conditioned F_phi has a wider input)
        extra = {"task_embedding": {"n_tasks": n_tasks}} if n_tasks else {}
        mlp, _ = _predictor_params(preset("cpu_small", extra))
        diffusion = preset("cpu_small", {**extra, **GUIDANCE_VARIANTS["diffusion_predictor"]})
        matched, width = _predictor_params(diffusion)
        assert abs(matched - mlp) / mlp < 0.005
        assert width >= 100


@pytest.mark.fast
def test_paper_preset_overhead_is_small_and_from_trend_and_gate() -> None:
    rows = {r["variant"]: r for r in variant_table("robotwin_mixed")}
    dp3, ours = rows["dp3"], rows["ours"]
    assert 250e6 < dp3["params"] < 270e6  # paper: 262.43M
    assert 2.0 < ours["overhead_pct"] < 4.0  # paper: +3.52%
    modules = ours["modules"]
    assert modules["injection"] + modules["trend"] + modules["fuse"] == ours["overhead"]
    assert rows["bottleneck"]["params"] == ours["params"]


@pytest.mark.fast
def test_mixed_training_conditions_the_trend_latent_on_the_task(synthetic_zarr: Path) -> None:
    """Mixed training: the shared task embedding enters F_phi, so z changes with the task id
    (and dp3 gets the same embedding in its global condition); per-task training is unchanged."""
    torch.manual_seed(0)
    mixed = tiny_config({"task_embedding": {"n_tasks": 3, "dim": 8}})
    policy = fit_policy(mixed, ReplayBuffer.load(synthetic_zarr)).eval()
    obs = _batch(synthetic_zarr, mixed, 2)["obs"]
    z0 = policy.encode({**obs, "task_id": torch.zeros(2, dtype=torch.long)}).z
    z2 = policy.encode({**obs, "task_id": torch.full((2,), 2, dtype=torch.long)}).z
    assert not torch.allclose(z0, z2)
    off = tiny_config(
        {"task_embedding": {"n_tasks": 3, "dim": 8}, "trend": {"task_conditioned": False}}
    )
    blind = fit_policy(off, ReplayBuffer.load(synthetic_zarr)).eval()
    b0 = blind.encode({**obs, "task_id": torch.zeros(2, dtype=torch.long)}).z
    b2 = blind.encode({**obs, "task_id": torch.full((2,), 2, dtype=torch.long)}).z
    assert torch.equal(b0, b2)  # the ablation: a trend encoder that never sees the task
    assert param_counts(mixed)["total"] - param_counts(off)["total"] == 8 * 32  # F_phi's input
    # Per task (no embedding) the field changes nothing: same parameters, same latent.
    per_task_on, per_task_off = tiny_config(), tiny_config({"trend": {"task_conditioned": False}})
    assert param_counts(per_task_on) == param_counts(per_task_off)
    torch.manual_seed(1)
    a = fit_policy(per_task_on, ReplayBuffer.load(synthetic_zarr)).eval()
    torch.manual_seed(1)
    b = fit_policy(per_task_off, ReplayBuffer.load(synthetic_zarr)).eval()
    plain = _batch(synthetic_zarr, per_task_on, 2)["obs"]
    assert torch.equal(a.encode(plain).z, b.encode(plain).z)
