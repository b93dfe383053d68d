"""Backbones are plug-ins (core_policy.backbones): MTGPolicy and core_policy.params know none."""

from __future__ import annotations

from typing import Any

import pytest
import torch
import torch.nn.functional as F
from torch import nn

from core_policy.backbones import (
    BACKBONES,
    ACTPolicyBackbone,
    EarlyFusion,
    Encoded,
    PolicyBackbone,
    UNetBackbone,
    backbone_class,
    n_params,
)
from core_policy.config import PolicyConfig
from core_policy.params import param_counts
from core_policy.policy import MTGPolicy
from core_policy.unet import ConditionalUnet1D

from .conftest import tiny_config
from .test_act import _batch, act_config

pytestmark = pytest.mark.fast


class ChunkMLP(PolicyBackbone):
    """A third backbone, for the test only: an MLP from [frames; u_t] to the chunk, L2 loss."""

    def __init__(self, cfg: PolicyConfig, frame_dim: int, task_dim: int) -> None:
        super().__init__()
        self.horizon = cfg.horizon
        trend = cfg.trend.psi_dim if cfg.trend.enabled else 0
        self.shape = (cfg.horizon.horizon, cfg.action_dim)
        n_in = cfg.horizon.n_obs * frame_dim + task_dim + trend
        self.net = nn.Linear(n_in, cfg.horizon.horizon * cfg.action_dim)

    @classmethod
    def param_counts(cls, module: nn.Module | None) -> tuple[dict[str, int], dict[str, int]]:
        return {"mlp_backbone": n_params(module)}, {}

    def condition(self, enc: Encoded, hook: nn.Module | None) -> torch.Tensor:
        parts = [enc.frames.flatten(1)] + [p for p in (enc.task, enc.trend) if p is not None]
        return torch.cat(parts, dim=-1)  # (B, N * d + te + psi)

    def training_loss(
        self, cond: torch.Tensor, action: torch.Tensor, draws: Any = None
    ) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        loss = F.mse_loss(self.generate(cond, None, None), action)
        return loss, {"loss_mlp": loss}

    def generate(self, cond: Any, generator: Any, noise: Any) -> torch.Tensor:
        return self.net(cond).view(len(cond), *self.shape)  # (B, H, A)


def test_the_registry_holds_both_backbones_and_each_is_its_original_module() -> None:
    assert {"unet": UNetBackbone, "act": ACTPolicyBackbone} == BACKBONES
    with pytest.raises(KeyError, match="registered"):
        backbone_class("transformer")
    unet, act = MTGPolicy(tiny_config()), MTGPolicy(act_config("act_trend"))
    assert isinstance(unet.backbone, ConditionalUnet1D) and unet.backbone is unet.unet
    assert unet.act is None and isinstance(unet.fuse, EarlyFusion)
    assert act.backbone is act.act and act.unet is None and act.fuse is None
    assert act.act.trend_proj is not None  # ACT's trend hook: one token, inside the backbone
    assert MTGPolicy(tiny_config({"trend": {"enabled": False}})).fuse is None


def test_a_third_backbone_plugs_in_without_touching_the_policy(monkeypatch) -> None:
    monkeypatch.setitem(BACKBONES, "mlp", ChunkMLP)
    for trend in (False, True):
        cfg = tiny_config({"trend": {"enabled": trend}}).model_copy(update={"backbone": "mlp"})
        policy = MTGPolicy(cfg)
        assert isinstance(policy.mlp, ChunkMLP) and policy.unet is None and policy.act is None
        batch = _batch()
        loss, metrics = policy.compute_loss(batch)
        loss.backward()
        assert list(metrics) == ["loss", "loss_mlp", "loss_future"]
        assert (metrics["loss_future"] > 0) == trend
        assert policy.eval().predict_action(batch["obs"]).shape == (4, 6, 4)
        counts = param_counts(cfg)
        assert counts["mlp_backbone"] == n_params(policy.mlp) and counts["unet_backbone"] == 0
