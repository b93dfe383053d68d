"""Parameter accounting without training: ``python -m core_policy.params [--preset NAME] [--json]``.

The model is built on the meta device, so counting the 270M-parameter paper preset allocates
no weights and takes well under a second.
"""

from __future__ import annotations

import argparse
import json

import torch

from core_policy.backbones import BACKBONES, n_params
from core_policy.config import PolicyConfig
from core_policy.policy import MTGPolicy
from core_policy.variants import (
    ARCHITECTURE_VARIANTS,
    GUIDANCE_VARIANTS,
    INJECTION_VARIANTS,
    PRESETS,
    REFERENCE_OF,
    preset,
)


def param_counts(cfg: PolicyConfig) -> dict[str, int]:
    """Total and per-module trainable parameter counts of the policy ``cfg`` describes.

    Keys: total, obs_encoder, unet_backbone, injection (gated FiLM / cross-attention branch),
    act_backbone (ACT's transformer, CVAE encoder and token projections; 0 for the UNet),
    trend (E_trend + F_phi + G_omega + psi), fuse, task_embedding.
    """
    with torch.device("meta"):
        policy = MTGPolicy(cfg)

    # Every backbone reports its always-present keys (0 when not built) in registry order,
    # and its details only when built: the keys and their order of the pre-registry table.
    always: dict[str, int] = {}
    details: dict[str, int] = {}
    for name, kind in BACKBONES.items():
        summary, detail = kind.param_counts(getattr(policy, name))
        always |= summary
        details |= detail
    counts = {
        "total": n_params(policy),
        "obs_encoder": n_params(policy.obs_encoder),
        **always,
        "trend": n_params(policy.trend),
        "fuse": n_params(policy.fuse),
        "task_embedding": n_params(policy.task_embed),
    }
    if policy.trend is not None:
        counts["trend.encoder"] = n_params(policy.trend.encoder)
        counts["trend.f_phi"] = n_params(policy.trend.f_phi)
        counts["trend.head"] = n_params(policy.trend.head)
        counts["trend.psi"] = n_params(policy.trend.psi)
    counts |= details
    return counts


def _axis(name: str) -> str:
    if name in GUIDANCE_VARIANTS:
        return "guidance"
    return "injection" if name in INJECTION_VARIANTS else "backbone"


def variant_table(preset_name: str) -> list[dict[str, object]]:
    """One row per guidance, injection and architecture variant: params and overhead vs its
    reference (dp3; act_trend vs act, so the row reads as the trend pathway's cost on ACT)."""
    variants = {**GUIDANCE_VARIANTS, **INJECTION_VARIANTS, **ARCHITECTURE_VARIANTS}
    totals = {name: param_counts(preset(preset_name, diff)) for name, diff in variants.items()}
    rows: list[dict[str, object]] = []
    for name, counts in totals.items():
        reference = REFERENCE_OF.get(name, "dp3")
        base = totals[reference]["total"]
        rows.append(
            {
                "variant": name,
                "axis": _axis(name),
                "params": counts["total"],
                "reference": reference,
                "overhead": counts["total"] - base,
                "overhead_pct": round(100.0 * (counts["total"] - base) / base, 3),
                "modules": counts,
            }
        )
    return rows


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--preset", default="robotwin_mixed", choices=sorted(PRESETS))
    parser.add_argument("--json", action="store_true", help="print a JSON list of rows")
    args = parser.parse_args(argv)
    rows = variant_table(args.preset)
    if args.json:
        print(json.dumps(rows, indent=2))
        return
    print(f"preset {args.preset}")
    print(f"{'variant':<22}{'axis':<11}{'params':>14}{'overhead':>13}{'%':>9}  vs")
    for r in rows:
        print(
            f"{r['variant']:<22}{r['axis']:<11}{r['params']:>14,}{r['overhead']:>+13,}"
            f"{r['overhead_pct']:>+9.3f}  {r['reference']}"
        )


if __name__ == "__main__":
    main()
