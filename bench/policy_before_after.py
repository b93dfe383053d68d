"""Before/after speed of the policy in one process: this checkout's core_policy against an older
commit's (a git worktree), interleaved round-robin so machine noise hits both alike.

    git worktree add /tmp/speed-before 653456f
    python bench/policy_before_after.py --before /tmp/speed-before [--repeats 10] [--threads 2]

Per variant (dp3, ours at ``cpu_small``, batch 32 training step, batch 1 predict_action with 10
DDIM steps): the training step is ``core_policy.train.make_train_step`` where the code has it,
else what ``train()`` did per step before it (loss, backward, plain AdamW, lr schedule,
diffusers EMAModel). Both sides get identical weights and batches. Prints a table and writes
bench/results/policy_before_after.json. Compare ratios; absolute times drift with machine load.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path
from typing import Any

import torch
from _checkout import load_core_policy

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from tests.core_policy.test_train_step import plain_step as _plain

ROOT = Path(__file__).resolve().parents[1]
VARIANTS = ("dp3", "ours")


def plain_step(mods: dict[str, Any], policy: torch.nn.Module, tc: Any):
    """What train() did per step before make_train_step existed (the tests' plain path)."""
    return _plain(policy, tc)[0]


def setup(
    mods: dict[str, Any], variant: str, state: dict | None, batch: dict, obs: dict,
    down_dims: list[int] | None = None,
):  # fmt: skip
    v = mods["variants"]
    diff = dict(v.GUIDANCE_VARIANTS[variant])
    if down_dims:
        diff["unet"] = {**diff.get("unet", {}), "down_dims": down_dims}
    cfg = v.preset("cpu_small", diff)
    policy = mods["policy"].MTGPolicy(cfg)
    if state is not None:
        policy.load_state_dict(state)
    tc = mods["config"].TrainConfig()
    if hasattr(mods["train"], "make_train_step"):
        step = mods["train"].make_train_step(policy, tc)
    else:
        step = plain_step(mods, policy, tc)

    def train_step() -> None:
        policy.train()
        step(batch)

    def predict() -> None:
        policy.eval()
        policy.predict_action(obs)

    return policy, train_step, predict


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--before", type=Path, required=True, help="worktree of the older commit")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--repeats", type=int, default=10)
    ap.add_argument(
        "--down-dims", type=int, nargs="+", default=None,
        help="UNet widths instead of cpu_small's (e.g. 32 64 128: the quickstart's)",
    )  # fmt: skip
    a = ap.parse_args()
    torch.set_num_threads(a.threads)
    names = ("config", "policy", "variants", "train")
    sides = {
        "before": load_core_policy(a.before.resolve(), names),
        "after": load_core_policy(ROOT, names),
    }
    impls = {}
    for variant in VARIANTS:
        torch.manual_seed(0)
        b, n = 32, 3
        batch = {
            "obs": {
                "point_cloud": torch.randn(b, n, 128, 3),
                "state": torch.randn(b, n, 9),
                "task_id": torch.zeros(b, dtype=torch.long),
            },
            "action": torch.randn(b, 8, 4),
            "future": torch.randn(b, 4, 2, 4),
        }
        obs = {k: x[:1].clone() for k, x in batch["obs"].items()}
        state = None
        for side, mods in sides.items():
            policy, step, predict = setup(mods, variant, state, batch, obs, a.down_dims)
            state = policy.state_dict()  # the same initial weights on both sides
            impls[(side, variant)] = (step, predict)
    times = {k: ([], []) for k in impls}
    for r in range(a.repeats + 2):
        for key, (step, predict) in impls.items():
            t0 = time.perf_counter()
            step()
            t1 = time.perf_counter()
            predict()
            t2 = time.perf_counter()
            if r >= 2:
                times[key][0].append(1e3 * (t1 - t0))
                times[key][1].append(1e3 * (t2 - t1))
    med = {k: (statistics.median(s), statistics.median(p)) for k, (s, p) in times.items()}
    rows = []
    for variant in VARIANTS:
        (bs, bp), (as_, ap_) = med[("before", variant)], med[("after", variant)]
        rows.append(
            {
                "variant": variant,
                "step_ms_before": round(bs, 1),
                "step_ms_after": round(as_, 1),
                "step_speedup": round(bs / as_, 3),
                "predict_ms_before": round(bp, 1),
                "predict_ms_after": round(ap_, 1),
                "predict_speedup": round(bp / ap_, 3),
            }
        )
    for side in sides:
        s0, p0 = med[(side, "dp3")]
        s1, p1 = med[(side, "ours")]
        rows.append(
            {
                "variant": f"ours/dp3 {side}",
                "step_ratio": round(s1 / s0, 3),
                "predict_ratio": round(p1 / p0, 3),
            }
        )
    print(
        f"cpu_small{' down_dims ' + str(a.down_dims) if a.down_dims else ''}, {a.threads} threads, train batch 32, predict batch 1 x 10 DDIM, median of {a.repeats}"
    )
    print(
        f"{'variant':<8}{'step before':>13}{'after':>8}{'speedup':>9}{'predict before':>16}{'after':>8}{'speedup':>9}"
    )
    for r in rows[: len(VARIANTS)]:
        print(
            f"{r['variant']:<8}{r['step_ms_before']:>13}{r['step_ms_after']:>8}{r['step_speedup']:>9}"
            f"{r['predict_ms_before']:>16}{r['predict_ms_after']:>8}{r['predict_speedup']:>9}"
        )
    for r in rows[len(VARIANTS) :]:
        print(f"{r['variant']:<18} step x{r['step_ratio']}  predict x{r['predict_ratio']}")
    out = ROOT / "bench" / "results" / "policy_before_after.json"
    out.parent.mkdir(exist_ok=True)
    out.write_text(
        json.dumps(
            {"threads": a.threads, "repeats": a.repeats, "before": str(a.before), "rows": rows},
            indent=2,
        )
    )


if __name__ == "__main__":
    main()
