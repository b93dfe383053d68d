"""The architecture variants of core_policy.variants: SimpleDP3's UNet switches, and every
preset's parameter table listing simple_dp3, act and act_trend."""

from __future__ import annotations

import pytest
import torch

from core_policy.config import UNetConfig
from core_policy.params import variant_table
from core_policy.policy import MTGPolicy
from core_policy.unet import ConditionalUnet1D, ResidualBlock
from core_policy.variants import ARCHITECTURE_VARIANTS, PRESETS, preset

from .conftest import tiny_config

pytestmark = pytest.mark.fast


def test_simple_dp3_has_one_block_per_level_and_one_mid_block() -> None:
    cfg = preset("cpu_small", ARCHITECTURE_VARIANTS["simple_dp3"])
    assert cfg.unet.down_dims == (256, 512, 1024) and cfg.unet.step_embed_dim == 256
    assert cfg.encoder.point_out_dim == 256 and not cfg.trend.enabled
    with torch.device("meta"):
        unet = MTGPolicy(cfg).unet
    assert unet is not None
    blocks = lambda level: [m for m in level if isinstance(m, ResidualBlock)]  # noqa: E731
    assert [len(blocks(level)) for level in (*unet.down, unet.mid, *unet.up)] == [1, 1, 1, 1, 1, 1]


def test_dp3_default_unet_keeps_two_blocks_per_level_and_two_mid_blocks() -> None:
    unet = ConditionalUnet1D(4, 10, UNetConfig(down_dims=(16, 32), n_groups=4, step_embed_dim=16))
    sizes = [sum(isinstance(m, ResidualBlock) for m in lvl) for lvl in (*unet.down, unet.mid)]
    assert sizes == [2, 2, 2]


@pytest.mark.parametrize(
    "switches",
    [
        {"use_mid_condition": False},
        {"use_down_condition": False, "use_up_condition": False},
        {"condition_type": "add"},
    ],
)
def test_conditioning_switches(switches: dict) -> None:
    cfg = UNetConfig(
        down_dims=(16, 32), n_groups=4, step_embed_dim=16, blocks_per_level=1, mid_blocks=1,
        **switches,
    )  # fmt: skip
    torch.manual_seed(0)
    unet = ConditionalUnet1D(4, 10, cfg)
    where = {"down": unet.down, "mid": [unet.mid], "up": unet.up}
    for part, levels in where.items():
        on = getattr(cfg, f"use_{part}_condition")
        for level in levels:
            res = level[0]
            assert (res.film is not None) == on
            if on:
                width = res.film[1].out_features
                channels = res.block1[0].out_channels
                assert width == (2 * channels if cfg.condition_type == "film" else channels)
    x, t = torch.randn(2, 8, 4), torch.tensor([1, 50])
    a, b = unet(x, t, torch.randn(2, 10)), unet(x, t, torch.randn(2, 10))
    assert a.shape == (2, 8, 4)
    assert not torch.allclose(a, b)  # some block still reads the condition


def test_simple_dp3_policy_trains_one_step() -> None:
    policy = MTGPolicy(tiny_config({**ARCHITECTURE_VARIANTS["simple_dp3"], "encoder": {}}))
    batch = {
        "obs": {"point_cloud": torch.randn(2, 3, 32, 3), "state": torch.randn(2, 3, 9)},
        "action": torch.randn(2, 8, 4),
        "future": torch.randn(2, 4, 2, 4),
    }
    loss, metrics = policy.compute_loss(batch)
    loss.backward()
    assert torch.isfinite(loss) and "loss_diff" in metrics


@pytest.mark.parametrize("name", sorted(PRESETS))
def test_every_preset_lists_the_architecture_variants(name: str) -> None:
    rows = {r["variant"]: r for r in variant_table(name)}
    assert {"simple_dp3", "act", "act_trend"} <= set(rows)
    act, trend = rows["act"], rows["act_trend"]
    assert act["axis"] == "backbone" and trend["reference"] == "act"
    assert act["modules"]["unet_backbone"] == 0 and act["modules"]["act_backbone"] > 0
    m = trend["modules"]
    # ACT + Trend's overhead: the trend pathway, its token's projection and position embedding
    d_model = preset(name).act.d_model
    assert trend["overhead"] == m["trend"] + m["act.trend_token"] + d_model


def test_paper_preset_follows_robotwin_dp3_config() -> None:
    cfg = preset("robotwin_mixed")
    assert cfg.unet.step_embed_dim == 64 and cfg.encoder.point_out_dim == 128
    small = preset("cpu_small")
    assert small.unet.step_embed_dim == 128 and small.encoder.point_out_dim == 64
    rows = {r["variant"]: r for r in variant_table("robotwin_mixed")}
    assert 264.0e6 < rows["dp3"]["params"] < 264.5e6
    assert 3.3 < rows["ours"]["overhead_pct"] < 3.6  # paper: +3.52%
