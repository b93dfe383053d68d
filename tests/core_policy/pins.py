"""Cheap pins of what checkpoints and finished runs depend on, recorded from the pre-refactor code.

A checkpoint indexes its optimizer state by the order of ``policy.parameters()`` and its weights
by state_dict key; a finished run's numbers depend on the order in which construction draws from
the RNG (each parameter's initial values) and in which compute_loss / predict_action draw noise.
A refactor that reorders any of these still passes every shape test, so this module records, for
a few tiny presets, each parameter's name, shape and first initial values, the state_dict keys,
the first training loss and a sampled action block. ``tests/core_policy/test_pins.py`` compares
the live code against ``fixtures/construction_pins.json``, written by the code before the backbone
plug-in refactor (issue 22)::

    cd /tmp && PYTHONPATH=/tmp/wt-old python /work/main/tests/core_policy/pins.py --write

It imports only core_policy APIs that existed before the refactor, so either checkout can run it.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

import torch

FIXTURE = Path(__file__).resolve().parent / "fixtures" / "construction_pins.json"

# The tests' TINY config (conftest.py), spelled out so this file runs without pytest's package.
_TINY: dict[str, Any] = {
    "unet": {"down_dims": [16, 32], "step_embed_dim": 16, "n_groups": 4},
    "encoder": {
        "point_hidden": [16, 32],
        "point_out_dim": 16,
        "state_hidden": 16,
        "state_out_dim": 16,
    },
    "trend": {"hidden_dim": 32, "latent_dim": 32, "psi_dim": 16, "attn_heads": 4},
    "n_points": 32,
    "act": {
        "d_model": 32,
        "n_heads": 4,
        "enc_layers": 1,
        "dec_layers": 1,
        "cvae_layers": 1,
        "ff_dim": 64,
        "latent_dim": 8,
    },
}
_MIXED = {"task_embedding": {"n_tasks": 3, "dim": 8}}
# name -> (variant of core_policy.variants, extra diff)
PINNED: dict[str, tuple[str, dict[str, Any]]] = {
    "dp3": ("dp3", {}),
    "ours": ("ours", {}),
    "ours_mixed": ("ours", _MIXED),  # fuse before task_embed: both draw from the RNG at init
    "act": ("act", {}),
    "act_trend_mixed": ("act_trend", _MIXED),
}
_B = 4  # batch


def pinned_config(name: str):
    from core_policy.variants import (
        ARCHITECTURE_VARIANTS,
        GUIDANCE_VARIANTS,
        INJECTION_VARIANTS,
        deep_merge,
        preset,
    )

    variant, extra = PINNED[name]
    diff = {**GUIDANCE_VARIANTS, **INJECTION_VARIANTS, **ARCHITECTURE_VARIANTS}[variant]
    return preset("cpu_small", deep_merge(deep_merge(_TINY, diff), extra))


def _batch(cfg: Any) -> dict[str, Any]:
    g = torch.Generator().manual_seed(123)
    n, h = cfg.horizon.n_obs, cfg.horizon.horizon
    obs = {
        "point_cloud": torch.randn(_B, n, cfg.n_points, 3, generator=g),  # (B, N, P, 3)
        "state": torch.randn(_B, n, cfg.state_dim, generator=g),  # (B, N, D_s)
    }
    if cfg.task_embedding.n_tasks:
        obs["task_id"] = torch.arange(_B) % cfg.task_embedding.n_tasks  # (B,)
    return {
        "obs": obs,
        "action": torch.randn(_B, h, cfg.action_dim, generator=g),  # (B, H, A)
        "future": torch.randn(_B, len(cfg.trend.offsets), 2, 4, generator=g),  # (B, K, 2, 4)
    }


def record() -> dict[str, Any]:
    """The pins of every PINNED preset (plain JSON types)."""
    from core_policy.policy import MTGPolicy

    torch.set_num_threads(1)
    out: dict[str, Any] = {}
    for name in PINNED:
        cfg = pinned_config(name)
        torch.manual_seed(0)
        policy = MTGPolicy(cfg).train()
        params = [
            [key, list(p.shape), [float(v) for v in p.detach().flatten()[:3]]]
            for key, p in policy.named_parameters()
        ]
        batch = _batch(cfg)
        torch.manual_seed(1)  # what compute_loss draws: diffusion noise, timesteps, dropout, CVAE z
        _, metrics = policy.compute_loss(batch)
        policy.eval()
        g = torch.Generator().manual_seed(2)
        actions = policy.predict_action(batch["obs"], generator=g)  # (B, n_a, A)
        out[name] = {
            "parameters": params,
            "state_dict": list(policy.state_dict()),
            "metrics": metrics,
            "actions": actions[0].flatten().tolist(),
        }
    return out


def _dumps(pins: dict[str, Any]) -> str:
    """JSON with one line per parameter, so a diff of the fixture reads as a list of changes."""
    lines = ["{", f'"core_policy": {json.dumps(pins["core_policy"])},', '"pins": {']
    for i, (name, rec) in enumerate(pins["pins"].items()):
        lines.append(f"{json.dumps(name)}: {{")
        lines.append('"parameters": [')
        lines.append(",\n".join(json.dumps(row) for row in rec["parameters"]))
        lines.append("],")
        for key in ("state_dict", "metrics", "actions"):
            end = "," if key != "actions" else ""
            lines.append(f"{json.dumps(key)}: {json.dumps(rec[key])}{end}")
        lines.append("}," if i < len(pins["pins"]) - 1 else "}")
    lines += ["}", "}"]
    return "\n".join(lines) + "\n"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--write", action="store_true", help=f"write {FIXTURE.name}")
    args = parser.parse_args()
    import core_policy

    pins = {"core_policy": str(Path(core_policy.__file__).parent), "pins": record()}
    if args.write:
        FIXTURE.write_text(_dumps(pins))
        print(f"wrote {FIXTURE} from {pins['core_policy']}")
    else:
        print(json.dumps(pins, indent=1)[:2000])


if __name__ == "__main__":
    main()
