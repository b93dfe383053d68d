"""The one tiny policy of the tests and the benches' smoke runs: every module of the real
policy at a few units wide, so each variant trains in a blink on a CPU.

Plain data, no pytest: bench scripts import it too. tests/core_policy/pins.py and
bench/refactor_identity.py keep their own frozen copies on purpose: they must run unchanged
under old checkouts, where this file may not exist or may differ.
"""

from __future__ import annotations

from typing import Any

from core_policy.variants import deep_merge

TINY_POLICY: dict[str, Any] = {
    "unet": {"down_dims": [16, 32], "step_embed_dim": 16, "n_groups": 4},
    "encoder": {
        "point_hidden": [16, 32],
        "point_out_dim": 16,
        "state_hidden": 16,
        "state_out_dim": 16,
    },
    "trend": {"hidden_dim": 32, "latent_dim": 32, "psi_dim": 16, "attn_heads": 4},
}

# Only the UNet's width, for specs that are validated and planned but never trained (the
# "fake" benchmark): what a run key of theirs is made of stays short.
PLANNING_POLICY: dict[str, Any] = {"unet": {"down_dims": [16, 32], "n_groups": 4}}


def tiny_policy(diff: dict[str, Any] | None = None) -> dict[str, Any]:
    """A fresh copy of TINY_POLICY with ``diff`` merged in (nested dicts merge, the rest
    replaces: core_policy.variants.deep_merge)."""
    return deep_merge(TINY_POLICY, diff or {})
