"""ACT and ACT + Trend as configurations of the one policy (core_policy.act)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest
import torch
from pydantic import ValidationError

from core_policy.act import TemporalEnsembler
from core_policy.config import PolicyConfig, TrainConfig
from core_policy.policy import MTGPolicy
from core_policy.train import load_policy, make_train_step, train
from core_policy.variants import ARCHITECTURE_VARIANTS, deep_merge

from .conftest import tiny_config

pytestmark = pytest.mark.fast

# A tiny ACT: every part of the published model (CVAE encoder, encoder, decoder), one layer each.
TINY_ACT: dict[str, Any] = {
    "act": {
        "d_model": 32,
        "n_heads": 4,
        "enc_layers": 1,
        "dec_layers": 1,
        "cvae_layers": 1,
        "ff_dim": 64,
        "latent_dim": 8,
    }
}
TC = TrainConfig(epochs=3, batch_size=16, warmup_steps=2, seed=7)


def n_condition_tokens(cfg) -> int:  # type: ignore[no-untyped-def]
    """The tokens ACT's encoder should read: the latent, one per observed frame, the task
    embedding in mixed training, u_t with the trend pathway."""
    te, trend = cfg.task_embedding, cfg.trend
    return 1 + cfg.horizon.n_obs + (te.n_tasks > 0) + bool(trend.enabled)


def act_config(name: str, diff: dict[str, Any] | None = None) -> PolicyConfig:
    return tiny_config(deep_merge(deep_merge(ARCHITECTURE_VARIANTS[name], TINY_ACT), diff or {}))


def _batch(b: int = 4, n_tasks: int = 0) -> dict[str, Any]:
    obs: dict[str, torch.Tensor] = {
        "point_cloud": torch.randn(b, 3, 32, 3),
        "state": torch.randn(b, 3, 9),
    }
    if n_tasks:
        obs["task_id"] = torch.arange(b) % n_tasks
    return {"obs": obs, "action": torch.randn(b, 8, 4), "future": torch.randn(b, 4, 2, 4)}


@pytest.mark.parametrize("name", ["act", "act_trend"])
def test_shapes_and_no_diffusion_parts(name: str) -> None:
    policy = MTGPolicy(act_config(name))
    assert policy.unet is None and policy.fuse is None and policy.backbone is policy.act
    batch = _batch()
    loss, metrics = policy.compute_loss(batch)
    assert loss.shape == () and torch.isfinite(loss)
    assert {"loss", "loss_action", "loss_kl", "loss_future"} <= set(metrics)
    policy.eval()
    assert policy.predict_action(batch["obs"]).shape == (4, 6, 4)  # (B, n_a, A)
    assert policy.act is not None
    trend = torch.randn(4, policy.cfg.trend.psi_dim) if policy.trend is not None else None
    chunk = policy.act.predict(torch.randn(4, 3, policy.obs_encoder.out_dim), None, trend)
    assert chunk.shape == (4, 8, 4)  # the whole chunk (B, H, A)


def test_trend_token_changes_the_output_and_plain_act_has_none(monkeypatch) -> None:
    seen: list[int] = []

    def count_tokens(_module: torch.nn.Module, args: tuple) -> None:
        seen.append(args[0].shape[1])

    plain = MTGPolicy(act_config("act", {"task_embedding": {"n_tasks": 2}})).eval()
    trend = MTGPolicy(act_config("act_trend", {"task_embedding": {"n_tasks": 2}})).eval()
    assert plain.trend is None and plain.act.trend_proj is None
    assert trend.trend is not None and trend.act.trend_proj is not None
    obs = _batch(n_tasks=2)["obs"]
    for policy in (plain, trend):
        policy.act.encoder.register_forward_pre_hook(count_tokens)
        policy.predict_action(obs)
    # [style; task; frames x 3] and [style; task; trend; frames x 3]
    assert seen == [1 + 1 + 3, 1 + 1 + 1 + 3]
    assert seen == [n_condition_tokens(plain.cfg), n_condition_tokens(trend.cfg)]

    before = trend.predict_action(obs)
    guidance = trend.trend.guidance
    monkeypatch.setattr(trend.trend, "guidance", lambda z: guidance(z) + 1.0)
    assert not torch.allclose(trend.predict_action(obs), before)


def test_cvae_encoder_and_target_head_run_in_training_only_and_inference_is_deterministic() -> None:
    policy = MTGPolicy(act_config("act_trend"))
    calls: list[str] = []
    policy.act.cvae.register_forward_hook(lambda *_: calls.append("cvae"))
    # G_omega, the future-target decoder head, is a training signal only (paper), in ACT too
    policy.trend.head.linear.register_forward_hook(lambda *_: calls.append("head"))
    batch = _batch()
    policy.compute_loss(batch)
    assert sorted(calls) == ["cvae", "head"]
    policy.eval()
    g = lambda s: torch.Generator().manual_seed(s)  # noqa: E731
    first = policy.predict_action(batch["obs"], g(0))
    second = policy.predict_action(batch["obs"], g(1))  # ACT draws no noise: z = 0
    assert sorted(calls) == ["cvae", "head"]
    torch.testing.assert_close(first, second)


def test_kl_enters_the_training_loss_with_its_weight() -> None:
    torch.manual_seed(0)
    batch = _batch()
    for weight in (0.0, 10.0):
        policy = MTGPolicy(act_config("act", {"act": {"kl_weight": weight, "dropout": 0.0}}))
        loss, m = policy.compute_loss(batch)
        assert m["loss_kl"] > 0  # the posterior is not the prior at init
        assert loss.item() == pytest.approx(m["loss_action"] + weight * m["loss_kl"], rel=1e-5)


@pytest.mark.parametrize("name", ["act", "act_trend"])
def test_loss_falls_on_a_tiny_synthetic_set(name: str, synthetic_zarr: Path) -> None:
    losses: dict[int, dict[str, float]] = {}
    cfg = TrainConfig(epochs=8, batch_size=16, warmup_steps=2, lr=1e-3, seed=0)
    train(act_config(name), cfg, synthetic_zarr, log=lambda m, s: losses.__setitem__(s, m))
    assert losses[8]["loss"] < 0.6 * losses[1]["loss"]
    assert losses[8]["loss_action"] < losses[1]["loss_action"]
    if name == "act_trend":
        assert losses[8]["loss_future"] < losses[1]["loss_future"]


def test_make_train_step_trains_act() -> None:
    policy = MTGPolicy(act_config("act_trend"))
    policy.normalizer.fit(
        {
            "action": torch.randn(50, 4),
            "state": torch.randn(50, 9),
            "point_cloud": torch.randn(50, 3),
        }
    )
    step = make_train_step(policy, TC.model_copy(update={"warmup_steps": 0}))  # lr > 0 at once
    before = [p.detach().clone() for p in policy.act.parameters()]
    metrics = step(_batch())
    assert set(metrics) >= {"loss", "loss_action", "loss_kl", "loss_future"}
    assert any(not torch.equal(a, b) for a, b in zip(before, policy.act.parameters(), strict=True))


def test_checkpoint_resume_gives_the_identical_next_loss(
    synthetic_zarr: Path, tmp_path: Path
) -> None:
    cfg = act_config("act_trend")  # dropout 0.1: the RNG state must round-trip too
    full: dict[int, float] = {}
    train(cfg, TC, synthetic_zarr, log=lambda m, s: full.__setitem__(s, m["loss"]))

    def interrupt(epoch: int, _policy: object) -> None:
        if epoch == 2:
            raise KeyboardInterrupt  # dies in epoch 2's evaluation, after its checkpoint

    ckpt = tmp_path / "ckpt"
    with pytest.raises(KeyboardInterrupt):
        train(cfg, TC, synthetic_zarr, checkpoint_dir=ckpt, on_epoch_end=interrupt)
    resumed: dict[int, float] = {}
    result = train(
        cfg,
        TC,
        synthetic_zarr,
        checkpoint_dir=ckpt,
        log=lambda m, s: resumed.__setitem__(s, m["loss"]),
    )
    assert result.resumed_from_epoch == 2 and sorted(resumed) == [3]
    assert resumed[3] == full[3]
    reloaded = load_policy(result.checkpoint)
    assert reloaded.cfg.backbone == "act"
    obs = _batch()["obs"]
    torch.testing.assert_close(reloaded.predict_action(obs), result.policy.predict_action(obs))


def test_temporal_ensembling_weights_old_chunks_and_resets_per_episode() -> None:
    k = 0.5
    ens = TemporalEnsembler(k)
    # episode seed 3: chunk at step 0 says 0, 1, 2 for steps 0, 1, 2; chunk at step 1 says 10, ...
    c0 = torch.tensor([[[0.0], [1.0], [2.0]]])  # (B=1, L=3, A=1)
    c1 = torch.tensor([[[10.0], [11.0], [12.0]]])
    assert ens(c0, torch.tensor([[3, 0]])).item() == 0.0
    w = torch.exp(-k * torch.arange(2.0))
    expected = (w[0] * 1.0 + w[1] * 10.0) / w.sum()
    assert ens(c1, torch.tensor([[3, 1]])).item() == pytest.approx(expected.item())
    # another episode in the same batch slot starts afresh at step 0
    assert ens(c1, torch.tensor([[4, 0]])).item() == 10.0
    assert ens(c1, torch.tensor([[3, 0]])).item() == 10.0


def test_temporal_ensembling_in_the_policy_needs_episode_keys() -> None:
    policy = MTGPolicy(
        act_config("act", {"act": {"temporal_ensemble": True}, "horizon": {"n_action": 1}})
    ).eval()
    assert policy.wants_episode
    obs = _batch(2)["obs"]
    out = policy.predict_action(obs, episode=torch.tensor([[0, 0], [1, 0]]))
    assert out.shape == (2, 1, 4)
    with pytest.raises(ValueError, match="episode"):
        policy.predict_action(obs)


def test_config_rejects_what_act_cannot_do() -> None:
    with pytest.raises(ValidationError, match="n_action 1"):
        act_config("act", {"act": {"temporal_ensemble": True}})
    with pytest.raises(ValidationError, match="UNet placement"):
        act_config("act_trend", {"trend": {"injection": "cross_attention"}})
    with pytest.raises(ValidationError, match="must divide d_model"):
        act_config("act", {"act": {"n_heads": 5}})
    # the UNet's horizon/levels rule does not bind ACT
    act_config("act", {"unet": {"down_dims": [16, 32, 64, 128]}, "horizon": {"horizon": 10}})


def test_act_fields_are_serialized_only_when_set() -> None:
    # tiny_config() is cpu_small, which sizes ACT: a UNet's dump (its run key) never shows it
    unet = tiny_config().model_dump(mode="json")
    assert "backbone" not in unet and "act" not in unet
    assert "blocks_per_level" not in unet["unet"]
    assert PolicyConfig.model_validate(unet).model_dump(mode="json") == unet
    act = act_config("act_trend").model_dump(mode="json")
    assert act["backbone"] == "act" and act["act"]["d_model"] == 32
    assert PolicyConfig.model_validate(act) == act_config("act_trend")
    simple = tiny_config(ARCHITECTURE_VARIANTS["simple_dp3"]).model_dump(mode="json")
    assert simple["unet"]["blocks_per_level"] == 1 and simple["unet"]["mid_blocks"] == 1


def test_the_evaluator_hands_episode_keys_to_temporal_ensembling() -> None:
    import numpy as np

    from core_policy.evaluate import EPISODE_KEY, torch_policy_fn

    policy = MTGPolicy(
        act_config("act", {"act": {"temporal_ensemble": True}, "horizon": {"n_action": 1}})
    ).eval()
    chunks: list[torch.Tensor] = []

    class Spy(TemporalEnsembler):
        def __call__(self, chunk: torch.Tensor, episode: torch.Tensor) -> torch.Tensor:
            chunks.append(chunk.clone())
            return super().__call__(chunk, episode)

    k = policy.cfg.act.ensemble_k
    policy.act.ensembler = Spy(k)
    fn = torch_policy_fn(policy, generator_seed=0)
    obs = {key: v.numpy() for key, v in _batch(2)["obs"].items()}
    first = fn({**obs, EPISODE_KEY: np.array([[5, 0], [6, 0]])})
    second = fn({**obs, EPISODE_KEY: np.array([[5, 1], [6, 1]])})
    assert first.shape == second.shape == (2, 1, 4)
    np.testing.assert_allclose(first[:, 0], chunks[0][:, 0].numpy())
    w0, w1 = 1.0, float(np.exp(-k))  # step 1: chunk 0's second action (older) and chunk 1's first
    expected = (w0 * chunks[0][:, 1] + w1 * chunks[1][:, 0]) / (w0 + w1)
    np.testing.assert_allclose(second[:, 0], expected.numpy(), rtol=1e-5, atol=1e-6)
