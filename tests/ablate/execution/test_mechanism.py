"""The mechanism probe (ablate/execution/mechanism.py): what it reads per variant, and that
reading it changes no number of training."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import torch

from ablate.execution.mechanism import MechanismProbe, _future_metrics
from core_policy.config import TrainConfig
from core_policy.data import ReplayBuffer
from core_policy.synthetic import make_synthetic_dataset
from core_policy.train import build_sampler, fit_policy, make_train_step
from core_policy.variants import GUIDANCE_VARIANTS, INJECTION_VARIANTS
from tests.core_policy.conftest import tiny_config

pytestmark = pytest.mark.fast


@pytest.fixture(scope="module")
def synthetic_zarr(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return make_synthetic_dataset(
        tmp_path_factory.mktemp("data") / "syn.zarr", n_episodes=6, length=30, n_points=32
    )  # more windows than the probe takes, so that seeds choose different ones


VARIANTS = {**GUIDANCE_VARIANTS, **INJECTION_VARIANTS}
TC = TrainConfig(batch_size=8, seed=3)


def _probe(name: str, zarr: Path, seed: int = 3) -> tuple[MechanismProbe, torch.nn.Module]:
    cfg = tiny_config(VARIANTS[name])
    policy = fit_policy(cfg, ReplayBuffer.load(zarr))
    return MechanismProbe(cfg, TC, zarr, seed), policy


def test_ours_reads_a_closed_gate_at_init_and_a_trend_that_reaches_the_actions(
    synthetic_zarr: Path,
) -> None:
    probe, policy = _probe("ours", synthetic_zarr)
    out = probe(policy.eval())
    sites = sorted(k for k in out if k.startswith("gate/"))
    assert sites and all(k.startswith("gate/mid.") for k in sites)  # the bottleneck only
    # alpha, beta start at zero: the gate is open by sigmoid(-2) but modulates nothing yet
    assert out["gate"] == pytest.approx(1 / (1 + math.exp(2)), abs=0.05)
    assert out["film_rel"] == 0.0
    assert out["trend_effect"] > 0  # u_t still enters through F_fuse
    assert {"future_mse", "future_probe_r2", "latency_ms"} <= set(out)
    assert out["latency_ms"] > 0


def test_each_variant_reports_the_parts_it_has(synthetic_zarr: Path) -> None:
    seen = {name: set(_probe(name, synthetic_zarr)[0](_probe(name, synthetic_zarr)[1])) for name in
            ("dp3", "no_gate", "all_blocks", "cross_attention", "explicit_points")}  # fmt: skip
    assert seen["dp3"] == {"latency_ms"}  # no trend pathway, no injection site
    assert "gate" not in seen["no_gate"] and "trend_effect" in seen["no_gate"]
    gated = [k for k in seen["all_blocks"] if k.startswith("gate/")]
    assert any(k.startswith("gate/down.") for k in gated) and any("mid." in k for k in gated)
    assert "gate" not in seen["cross_attention"] and "film_rel" in seen["cross_attention"]
    assert "future_mse" in seen["explicit_points"]  # its decoded-point error


def test_probe_windows_are_the_same_for_every_variant_of_a_seed(synthetic_zarr: Path) -> None:
    a, _ = _probe("ours", synthetic_zarr)
    b, _ = _probe("no_future_loss", synthetic_zarr)
    c, _ = _probe("ours", synthetic_zarr, seed=4)
    assert torch.equal(a.batch["obs"]["point_cloud"], b.batch["obs"]["point_cloud"])
    assert not torch.equal(a.batch["obs"]["point_cloud"], c.batch["obs"]["point_cloud"])


@pytest.mark.parametrize("name", ["ours", "diffusion_predictor", "cross_attention"])
def test_probing_between_steps_changes_no_number_of_training(
    name: str, synthetic_zarr: Path
) -> None:
    """Train 3 steps with the probe run after each, and 3 without: the same losses, weights
    and global RNG state; the policy keeps its train mode."""
    cfg = tiny_config(VARIANTS[name])
    buffer = ReplayBuffer.load(synthetic_zarr)
    sampler = build_sampler(cfg, TC, buffer)
    batches = [sampler.batch(np.arange(i * 8, i * 8 + 8)) for i in range(3)]
    probe = MechanismProbe(cfg, TC, synthetic_zarr, TC.seed)

    def train(with_probe: bool) -> tuple[list[float], torch.nn.Module, torch.Tensor]:
        torch.manual_seed(0)
        policy = fit_policy(cfg, buffer).train()
        step = make_train_step(policy, TC)
        losses = []
        for batch in batches:
            losses.append(step(batch)["loss"])
            if with_probe:
                probe(policy)
                assert policy.training
        return losses, policy, torch.random.get_rng_state()

    plain, probed = train(False), train(True)
    assert plain[0] == probed[0]
    for p, q in zip(plain[1].parameters(), probed[1].parameters(), strict=True):
        assert torch.equal(p, q)
    assert torch.equal(plain[2], probed[2])


def test_the_ridge_probe_finds_a_latent_that_encodes_the_future() -> None:
    """R^2 near 1 for a latent that is a linear image of the targets, near 0 (or below) for
    noise; the head's own error is what the head predicts."""

    class Head:
        def predict(self, z: torch.Tensor) -> torch.Tensor:
            return torch.zeros(len(z), 8)

    class Policy:
        class trend:
            head = Head()

    gen = torch.Generator().manual_seed(0)
    future = torch.randn(200, 1, 2, 4, generator=gen)  # (B, K, 2, 4)
    mix = torch.randn(8, 16, generator=gen)
    encoded = _future_metrics(Policy, future.flatten(1) @ mix, future)
    noise = _future_metrics(Policy, torch.randn(200, 16, generator=gen), future)
    assert encoded["future_probe_r2"] > 0.99
    assert noise["future_probe_r2"] < 0.2
    assert encoded["future_mse"] == pytest.approx(float((future**2).mean()))
