"""Training-step time and inference latency of the policy variants vs a reference (DP3 by default).

Config: the `cpu_small` preset (down_dims 64/128/256, 128 points, N=3, H=8), batch 32 for a
training step (core_policy.train.make_train_step: loss + backward + fused AdamW + lr schedule +
EMA, what train() runs), batch 1 with 10 DDIM steps for predict_action. For the public DP3 code
at the same config, time ../shared/peer/side_by_side.py (same process, ratios only); for the
speed-up over an older commit, bench/policy_before_after.py.
Variants are interleaved round-robin so that machine noise hits them alike; ratios vs dp3 are
reported from the same run. ACT vs ACT + Trend: --variants act,act_trend --reference act (ACT
predicts its chunk in one pass: "predict" is one forward, not 10 DDIM steps).
DP from images (dp) gets random uint8 frames of --image-size pixels.
Usage: python bench/policy_speed.py [--threads 2] [--repeats 20] [--variants a,b] [--reference a]
       [--image-size 84] [--out policy_speed.json]"""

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
from core_policy.variants import (
    ARCHITECTURE_VARIANTS,
    GUIDANCE_VARIANTS,
    INJECTION_VARIANTS,
    preset,
)


def _batch(cfg, b: int, image_size: int) -> dict:
    n, h = cfg.horizon.n_obs, cfg.horizon.horizon
    obs = {
        "point_cloud": torch.randn(b, n, cfg.n_points, 3),
        "state": torch.randn(b, n, cfg.state_dim),
        "task_id": torch.zeros(b, dtype=torch.long),
    }
    if cfg.encoder.observation == "image":  # dp: rendered frames, (B, N, S, S, 3) uint8
        obs["image"] = torch.randint(0, 256, (b, n, image_size, image_size, 3), dtype=torch.uint8)
    return {
        "obs": obs,
        "action": torch.randn(b, h, cfg.action_dim),
        "future": torch.randn(b, len(cfg.trend.offsets), 2, 4),
    }


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--repeats", type=int, default=20)
    ap.add_argument("--variants", default="dp3,ours,no_gate,all_blocks,cross_attention")
    ap.add_argument("--reference", default="dp3", help="the variant ratios are taken against")
    ap.add_argument(
        "--clock",
        choices=["wall", "cpu"],
        default="wall",
        help="cpu: this process's CPU time (time.process_time), steadier than wall time when "
        "the machine is shared (e.g. run under nice beside a study); sums all threads",
    )
    ap.add_argument("--bf16", action="store_true", help="bf16 autocast for the training step")
    ap.add_argument("--image-size", type=int, default=84, help="frame size of image variants (dp)")
    ap.add_argument("--out", default="policy_speed.json", help="file name under bench/results/")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    catalogue = {**GUIDANCE_VARIANTS, **INJECTION_VARIANTS, **ARCHITECTURE_VARIANTS}
    names = args.variants.split(",")
    ref = args.reference
    if ref not in names:
        raise SystemExit(f"--reference {ref} must be one of --variants {names}")
    setups = {}
    for name in names:
        cfg = preset("cpu_small", catalogue[name])
        policy = MTGPolicy(cfg)
        step = make_train_step(policy, TrainConfig(bf16=args.bf16))
        setups[name] = (
            policy,
            step,
            _batch(cfg, 32, args.image_size),
            _batch(cfg, 1, args.image_size)["obs"],
        )
    clock = time.perf_counter if args.clock == "wall" else time.process_time
    step_ms: dict[str, list[float]] = {n: [] for n in names}
    infer_ms: dict[str, list[float]] = {n: [] for n in names}
    for rep in range(args.repeats + 2):  # 2 warm-up rounds
        for name in names:
            policy, step, batch, obs = setups[name]
            policy.train()
            t0 = clock()
            step(batch)
            t1 = clock()
            policy.eval()
            policy.predict_action(obs)
            t2 = clock()
            if rep >= 2:
                step_ms[name].append(1e3 * (t1 - t0))
                infer_ms[name].append(1e3 * (t2 - t1))
    rows = []
    base_s, base_i = (statistics.median(step_ms[ref]), statistics.median(infer_ms[ref]))
    for name in names:
        s, i = statistics.median(step_ms[name]), statistics.median(infer_ms[name])
        params = sum(p.numel() for p in setups[name][0].parameters())
        rows.append(
            {
                "variant": name,
                "params": params,
                "train_step_ms": round(s, 1),
                f"train_ratio_vs_{ref}": round(s / base_s, 3),
                "predict_ms": round(i, 1),
                f"predict_ratio_vs_{ref}": round(i / base_i, 3),
            }
        )
    print(
        f"cpu_small, {args.threads} threads, train batch 32{' bf16' if args.bf16 else ''}, "
        f"predict batch 1 x 10 DDIM steps, median of {args.repeats}, {args.clock} clock"
    )
    x = f"x {ref}"
    print(f"{'variant':<18}{'params':>11}{'step ms':>10}{x:>10}{'predict ms':>12}{x:>10}")
    for r in rows:
        print(
            f"{r['variant']:<18}{r['params']:>11,}{r['train_step_ms']:>10}"
            f"{r[f'train_ratio_vs_{ref}']:>10}{r['predict_ms']:>12}{r[f'predict_ratio_vs_{ref}']:>10}"
        )
    out = Path(__file__).parent / "results" / args.out
    out.parent.mkdir(exist_ok=True)
    out.write_text(
        json.dumps(
            {
                "threads": args.threads,
                "bf16": args.bf16,
                "clock": args.clock,
                "reference": ref,
                "rows": rows,
            },
            indent=2,
        )
    )


if __name__ == "__main__":
    main()
