"""Training-step time and inference latency of every guidance/injection variant vs DP3.

Config: the `cpu_small` preset (down_dims 64/128/256, 128 points, N=3, H=8), batch 32 for a
training step (core_policy.train.make_train_step: loss + backward + fused AdamW + lr schedule +
EMA, what train() runs), batch 1 with 10 DDIM steps for predict_action. For the public DP3 code
at the same config, time ../shared/peer/side_by_side.py (same process, ratios only); for the
speed-up over an older commit, bench/policy_before_after.py.
Variants are interleaved round-robin so that machine noise hits them alike; ratios vs dp3 are
reported from the same run.  Usage: python bench/policy_speed.py [--threads 2] [--repeats 20]"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from pathlib import Path

import torch

from core_policy.config import TrainConfig
from core_policy.policy import MTGPolicy
from core_policy.train import make_train_step
from core_policy.variants import GUIDANCE_VARIANTS, INJECTION_VARIANTS, preset


def _batch(cfg, b: int) -> dict:
    n, h = cfg.horizon.n_obs, cfg.horizon.horizon
    return {
        "obs": {
            "point_cloud": torch.randn(b, n, cfg.n_points, 3),
            "state": torch.randn(b, n, cfg.state_dim),
            "task_id": torch.zeros(b, dtype=torch.long),
        },
        "action": torch.randn(b, h, cfg.action_dim),
        "future": torch.randn(b, len(cfg.trend.offsets), 2, 4),
    }


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--repeats", type=int, default=20)
    ap.add_argument("--variants", default="dp3,ours,no_gate,all_blocks,cross_attention")
    ap.add_argument("--bf16", action="store_true", help="bf16 autocast for the training step")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    catalogue = {**GUIDANCE_VARIANTS, **INJECTION_VARIANTS}
    names = args.variants.split(",")
    setups = {}
    for name in names:
        cfg = preset("cpu_small", catalogue[name])
        policy = MTGPolicy(cfg)
        step = make_train_step(policy, TrainConfig(bf16=args.bf16))
        setups[name] = (policy, step, _batch(cfg, 32), _batch(cfg, 1)["obs"])
    step_ms: dict[str, list[float]] = {n: [] for n in names}
    infer_ms: dict[str, list[float]] = {n: [] for n in names}
    for rep in range(args.repeats + 2):  # 2 warm-up rounds
        for name in names:
            policy, step, batch, obs = setups[name]
            policy.train()
            t0 = time.perf_counter()
            step(batch)
            t1 = time.perf_counter()
            policy.eval()
            policy.predict_action(obs)
            t2 = time.perf_counter()
            if rep >= 2:
                step_ms[name].append(1e3 * (t1 - t0))
                infer_ms[name].append(1e3 * (t2 - t1))
    rows = []
    base_s, base_i = (statistics.median(step_ms["dp3"]), statistics.median(infer_ms["dp3"]))
    for name in names:
        s, i = statistics.median(step_ms[name]), statistics.median(infer_ms[name])
        params = sum(p.numel() for p in setups[name][0].parameters())
        rows.append(
            {
                "variant": name,
                "params": params,
                "train_step_ms": round(s, 1),
                "train_ratio_vs_dp3": round(s / base_s, 3),
                "predict_ms": round(i, 1),
                "predict_ratio_vs_dp3": round(i / base_i, 3),
            }
        )
    print(
        f"cpu_small, {args.threads} threads, train batch 32{' bf16' if args.bf16 else ''}, "
        f"predict batch 1 x 10 DDIM steps, median of {args.repeats}"
    )
    print(f"{'variant':<18}{'params':>11}{'step ms':>10}{'x dp3':>8}{'predict ms':>12}{'x dp3':>8}")
    for r in rows:
        print(
            f"{r['variant']:<18}{r['params']:>11,}{r['train_step_ms']:>10}"
            f"{r['train_ratio_vs_dp3']:>8}{r['predict_ms']:>12}{r['predict_ratio_vs_dp3']:>8}"
        )
    out = Path(__file__).parent / "results" / "policy_speed.json"
    out.parent.mkdir(exist_ok=True)
    out.write_text(json.dumps({"threads": args.threads, "bf16": args.bf16, "rows": rows}, indent=2))


if __name__ == "__main__":
    main()
