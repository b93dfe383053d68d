"""Named policy presets and the paper's ablation variants, as config diffs over a base.

A variant is data (a nested dict merged into the base and re-validated), never code: the
specs in specs/ spell the same diffs, and ``python -m core_policy.params`` uses this catalogue.
"""

from __future__ import annotations

import copy
from typing import Any

from core_policy.config import PolicyConfig

# ACT at CPU scale: the ACT paper's depths (4 encoder, 7 decoder, 4 CVAE layers), heads (8),
# latent (32), KL weight (10) and dropout (0.1), with widths cut to a quarter (d_model 512 -> 128,
# feed-forward 3200 -> 800) as cpu_small cuts the UNet. specs/act.yaml spells the same values.
ACT_CPU: dict[str, Any] = {
    "d_model": 128,
    "n_heads": 8,
    "enc_layers": 4,
    "dec_layers": 7,
    "cvae_layers": 4,
    "ff_dim": 800,
    "dropout": 0.1,
    "latent_dim": 32,
    "kl_weight": 10.0,
}

PRESETS: dict[str, dict[str, Any]] = {
    # RoboTwin2.0 mixed training at paper scale: 14-d dual-arm state/action, 50 tasks. UNet and
    # encoder sizes are RoboTwin2.0's own DP3 config (policy/DP3/3D-Diffusion-Policy/
    # diffusion_policy_3d/config/robot_dp3.yaml: diffusion_step_embed_dim 64, encoder_output_dim
    # 128 "dual 128, raw 64", down_dims 512-1024-2048, kernel 5, 8 groups), not DP3's defaults.
    "robotwin_mixed": {
        "unet": {"down_dims": [512, 1024, 2048], "step_embed_dim": 64},
        "encoder": {"point_out_dim": 128},
        "state_dim": 14,
        "action_dim": 14,
        "n_points": 1024,
        "task_embedding": {"n_tasks": 50, "dim": 64},
    },
    # The CPU scale used by tests and the embedded MetaWorld quickstart; keeps DP3's defaults
    # (step embedding 128, point-encoder output 64) so timings against the reference code at the
    # same config stay like for like.
    "cpu_small": {
        "unet": {"down_dims": [64, 128, 256]},
        "act": ACT_CPU,  # read only by the ACT backbone (variants act, act_trend)
        "state_dim": 9,
        "action_dim": 4,
        "n_points": 128,
    },
}

GUIDANCE_VARIANTS: dict[str, dict[str, Any]] = {
    "dp3": {"trend": {"enabled": False}},
    "ours": {},
    "no_gate": {"trend": {"injection": "none"}},
    "diffusion_predictor": {"trend": {"predictor": "diffusion"}},
    "no_input_norm": {"trend": {"input_norm": False}},
    "no_future_loss": {"trend": {"lambda_future": 0.0}},
    "explicit_points": {"trend": {"conditioning": "explicit_points"}},
}
INJECTION_VARIANTS: dict[str, dict[str, Any]] = {
    "bottleneck": {"trend": {"injection": "bottleneck"}},
    "all_blocks": {"trend": {"injection": "all_blocks"}},
    "cross_attention": {"trend": {"injection": "cross_attention"}},
}
# Architecture transfer (paper, section "ACT"; DexArt and real-robot tables for SimpleDP3).
# simple_dp3: DP3's simple_dp3.py / simple_conditional_unet1d.py defaults: down_dims
# (256, 512, 1024), step embedding 256, encoder output 256, one residual block per level and a
# single mid block, FiLM with every use_*_condition switch on. No trend pathway (a baseline).
# act / act_trend: the ACT backbone (core_policy.act) at the ACT paper's sizes (ACTConfig
# defaults), without and with the trend pathway; the CPU spec (specs/act.yaml) scales them down.
ARCHITECTURE_VARIANTS: dict[str, dict[str, Any]] = {
    "simple_dp3": {
        "trend": {"enabled": False},
        "unet": {
            "down_dims": [256, 512, 1024],
            "step_embed_dim": 256,
            "blocks_per_level": 1,
            "mid_blocks": 1,
            "condition_type": "film",
            "use_down_condition": True,
            "use_mid_condition": True,
            "use_up_condition": True,
        },
        "encoder": {"point_out_dim": 256},
    },
    "act": {"backbone": "act", "trend": {"enabled": False}},
    "act_trend": {"backbone": "act"},
    # dp: Diffusion Policy from 2-D images (the paper's "DP"): DP3's UNet and schedule over
    # DP's image encoder (core_policy.image_encoder) instead of the PointNet; needs a benchmark
    # that renders frames (MetaWorld: image_size). No trend pathway (a baseline).
    "dp": {"trend": {"enabled": False}, "encoder": {"observation": "image"}},
}
# What each architecture variant's overhead is measured against (default: dp3).
REFERENCE_OF: dict[str, str] = {"act_trend": "act"}

OFFSET_SETS: dict[str, list[int]] = {
    "default": [5, 10, 15, 20],
    "seven": [5, 10, 15, 20, 25, 30, 35],
    "short": [2, 4, 6, 8],
    "long": [20, 30, 40, 50],
    "two": [5, 15],
    "single_near": [5],
    "single_far": [30],
}


def deep_merge(base: dict[str, Any], diff: dict[str, Any]) -> dict[str, Any]:
    """Recursively merge ``diff`` into a copy of ``base``; lists and scalars are replaced."""
    out = copy.deepcopy(base)
    for key, value in diff.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = deep_merge(out[key], value)
        else:
            out[key] = copy.deepcopy(value)
    return out


def preset(name: str, diff: dict[str, Any] | None = None) -> PolicyConfig:
    if name not in PRESETS:
        raise KeyError(f"unknown preset {name!r}; choose from {sorted(PRESETS)}")
    return PolicyConfig.model_validate(deep_merge(PRESETS[name], diff or {}))
