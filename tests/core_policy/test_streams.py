"""Common random numbers within a seed (core_policy/streams.py): variants of one seed start from
the same weights wherever they share a module, and draw the same numbers at every step."""

from __future__ import annotations

from typing import Any

import pytest
import torch

from core_policy import streams
from core_policy.config import TrainConfig
from core_policy.policy import MTGPolicy
from core_policy.streams import StepDraws, init_parameters
from core_policy.train import make_train_step
from core_policy.variants import ARCHITECTURE_VARIANTS, GUIDANCE_VARIANTS, INJECTION_VARIANTS

from .conftest import tiny_config
from .test_act import act_config

pytestmark = pytest.mark.fast

VARIANTS = {**GUIDANCE_VARIANTS, **INJECTION_VARIANTS}


def _config(name: str):
    if name in ARCHITECTURE_VARIANTS and name.startswith("act"):
        return act_config(name)
    return tiny_config({**VARIANTS, **ARCHITECTURE_VARIANTS}[name])


def _built(name: str, global_seed: int, seed: int) -> MTGPolicy:
    torch.manual_seed(global_seed)  # whatever the construction drew from the global stream
    return init_parameters(MTGPolicy(_config(name)), seed)


@pytest.mark.parametrize("name", [*VARIANTS, *ARCHITECTURE_VARIANTS])
def test_every_parameter_is_drawn_from_its_own_keyed_stream(name: str) -> None:
    """Built after any global draws, a variant's weights are a function of the seed alone: no
    parameter keeps a value drawn at construction (every module that owns one resets it)."""
    a, b = _built(name, 0, seed=7), _built(name, 12345, seed=7)
    for (key, x), (_, y) in zip(a.state_dict().items(), b.state_dict().items(), strict=True):
        assert torch.equal(x, y), key
    other = _built(name, 0, seed=8)
    moved = [k for k, v in other.state_dict().items() if not torch.equal(v, a.state_dict()[k])]
    assert len(moved) > len(a.state_dict()) // 3  # another seed, other weights


def test_the_global_stream_is_left_as_it_was() -> None:
    torch.manual_seed(5)
    before = torch.random.get_rng_state()
    init_parameters(MTGPolicy(tiny_config()), 1)
    after_build = torch.random.get_rng_state()
    torch.manual_seed(5)
    MTGPolicy(tiny_config())  # the construction's own draws, and nothing more
    assert torch.equal(after_build, torch.random.get_rng_state())
    assert not torch.equal(before, after_build)


def _shared(a: MTGPolicy, b: MTGPolicy) -> list[str]:
    sa, sb = a.state_dict(), b.state_dict()
    return [k for k in sa if k in sb and sa[k].shape == sb[k].shape]


@pytest.mark.parametrize("other", ["ours", "no_gate", "no_future_loss", "cross_attention"])
def test_dp3_and_a_variant_of_one_seed_share_the_weights_of_every_module_they_share(other) -> None:
    dp3, variant = _built("dp3", 0, seed=3), _built(other, 99, seed=3)
    shared = _shared(dp3, variant)
    assert sum(k.startswith("obs_encoder.") for k in shared) >= 6  # the whole point encoder
    assert sum(k.startswith("unet.") for k in shared) >= 30  # the UNet's blocks
    for key in shared:
        assert torch.equal(dp3.state_dict()[key], variant.state_dict()[key]), key
    # What only the variant has (the trend pathway) is its own: not a copy of anything.
    assert any(k.startswith("trend.") for k in variant.state_dict())


def _batch(cfg: Any, seed: int = 0) -> dict[str, Any]:
    g = torch.Generator().manual_seed(seed)
    n, h, b = cfg.horizon.n_obs, cfg.horizon.horizon, 6
    return {
        "obs": {
            "point_cloud": torch.randn(b, n, cfg.n_points, 3, generator=g),
            "state": torch.randn(b, n, cfg.state_dim, generator=g),
        },
        "action": torch.randn(b, h, cfg.action_dim, generator=g),
        "future": torch.randn(b, len(cfg.trend.offsets), 2, 4, generator=g),
    }


_NORMAL, _INTEGERS = StepDraws.normal_like, StepDraws.integers  # before any test wraps them


def _draws_of_training(name: str, steps: int, monkeypatch) -> list[tuple[str, int, torch.Tensor]]:
    """(purpose, step, tensor) of every keyed draw in ``steps`` training steps."""
    seen: list[tuple[str, int, torch.Tensor]] = []
    normal, integers = _NORMAL, _INTEGERS

    def record_normal(self, x, purpose):
        out = normal(self, x, purpose)
        seen.append((purpose, self.step, out.clone()))
        return out

    def record_integers(self, high, n, device, purpose):
        out = integers(self, high, n, device, purpose)
        seen.append((purpose, self.step, out.clone()))
        return out

    monkeypatch.setattr(StepDraws, "normal_like", record_normal)
    monkeypatch.setattr(StepDraws, "integers", record_integers)
    cfg = _config(name)
    policy = _built(name, 0, seed=11)
    policy.normalizer.fit(
        {"action": torch.randn(50, cfg.action_dim), "state": torch.randn(50, cfg.state_dim),
         "point_cloud": torch.randn(50, cfg.n_points, 3)}
    )  # fmt: skip
    step = make_train_step(policy, TrainConfig(seed=11, epochs=1, warmup_steps=1), total_steps=10)
    for i in range(steps):
        step(_batch(cfg, i))
    return seen


def test_variants_of_one_seed_draw_the_same_noise_and_timesteps_at_every_step(monkeypatch):
    def diffusion(draws):
        return [(p, s, t) for p, s, t in draws if p.startswith("diffusion/")]

    base = _draws_of_training("dp3", 3, monkeypatch)
    assert [(p, s) for p, s, _ in diffusion(base)] == [
        (purpose, s) for s in range(3) for purpose in (streams.DIFFUSION_NOISE,
                                                       streams.DIFFUSION_TIMESTEPS)
    ]  # fmt: skip
    for other in ("ours", "diffusion_predictor", "all_blocks"):
        draws = _draws_of_training(other, 3, monkeypatch)
        for (p, s, x), (q, r, y) in zip(diffusion(base), diffusion(draws), strict=True):
            assert (p, s) == (q, r) and torch.equal(x, y), (other, p, s)
    # The trend pathway's own noise is on its own streams: it moves no diffusion draw.
    trend = [p for p, _, _ in _draws_of_training("diffusion_predictor", 1, monkeypatch)]
    assert streams.TREND_NOISE in trend and streams.TREND_TIMESTEPS in trend


def test_streams_are_keyed_by_seed_purpose_and_step() -> None:
    x = torch.zeros(4, 3)
    same = StepDraws(1, 5).normal_like(x, streams.DIFFUSION_NOISE)
    assert torch.equal(same, StepDraws(1, 5).normal_like(x, streams.DIFFUSION_NOISE))
    for other in (StepDraws(2, 5), StepDraws(1, 6)):
        assert not torch.equal(same, other.normal_like(x, streams.DIFFUSION_NOISE))
    assert not torch.equal(same, StepDraws(1, 5).normal_like(x, streams.TREND_NOISE))
