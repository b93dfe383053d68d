"""Where a training step and a prediction spend their time: torch.profiler's top operators.

Config as bench/policy_speed.py (cpu_small, batch 32 training step through make_train_step,
batch 1 predict_action with 10 DDIM steps). Prints the top operators by self CPU time for each,
and the share of the total that is not inside any aten operator (Python and module dispatch).

    python bench/policy_profile.py [--variant dp3] [--threads 2] [--steps 10] [--top 15]
Writes bench/results/policy_profile_<variant>.json.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import torch
from torch.profiler import ProfilerActivity, profile

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from bench.policy_speed import _batch
from core_policy.config import TrainConfig
from core_policy.policy import MTGPolicy
from core_policy.train import make_train_step
from core_policy.variants import ARCHITECTURE_VARIANTS, GUIDANCE_VARIANTS, preset


def _top(prof, n: int, wall_us: float) -> list[dict]:
    events = sorted(prof.key_averages(), key=lambda e: -e.self_cpu_time_total)
    rows = [
        {"op": e.key, "calls": e.count, "self_ms": e.self_cpu_time_total / 1e3,
         "share": e.self_cpu_time_total / wall_us}
        for e in events[:n]
    ]  # fmt: skip
    return rows


def _report(name: str, prof, wall_s: float, reps: int, n: int) -> dict:
    wall_us = wall_s * 1e6
    total_self = sum(e.self_cpu_time_total for e in prof.key_averages())
    rows = _top(prof, n, wall_us)
    print(f"\n{name}: {1e3 * wall_s / reps:.1f} ms per call (wall, under the profiler)")
    print(f"{'operator':<44}{'calls':>8}{'self ms':>10}{'share':>8}")
    for r in rows:
        print(f"{r['op'][:43]:<44}{r['calls'] // reps:>8}{r['self_ms'] / reps:>10.2f}"
              f"{100 * r['share']:>7.1f}%")  # fmt: skip
    outside = max(0.0, 1 - total_self / wall_us)
    print(f"outside aten operators (Python, dispatch): {100 * outside:.1f}%")
    return {"ms_per_call": 1e3 * wall_s / reps, "top": rows, "outside_ops_share": outside}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--variant", default="dp3")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--steps", type=int, default=10)
    ap.add_argument("--top", type=int, default=15)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    diffs = {**GUIDANCE_VARIANTS, **ARCHITECTURE_VARIANTS}
    cfg = preset("cpu_small", diffs[args.variant])
    policy = MTGPolicy(cfg)
    step = make_train_step(policy, TrainConfig())
    batch = _batch(cfg, 32)
    obs = {k: v[:1] for k, v in batch["obs"].items()}
    for _ in range(3):
        step(batch)
        policy.predict_action(obs)
    out = {}
    with profile(activities=[ProfilerActivity.CPU]) as prof:
        t0 = time.perf_counter()
        for _ in range(args.steps):
            step(batch)
        wall = time.perf_counter() - t0
    out["train_step"] = _report("training step (batch 32)", prof, wall, args.steps, args.top)
    policy.eval()
    with profile(activities=[ProfilerActivity.CPU]) as prof:
        t0 = time.perf_counter()
        for _ in range(args.steps):
            policy.predict_action(obs)
        wall = time.perf_counter() - t0
    out["predict"] = _report("predict_action (batch 1, 10 DDIM)", prof, wall, args.steps, args.top)
    path = Path(__file__).parent / "results" / f"policy_profile_{args.variant}.json"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps({"variant": args.variant, "threads": args.threads, **out}, indent=2))
    print(f"\nwrote {path}")


if __name__ == "__main__":
    main()
