"""The PointNet's critical-point backward against autograd's, on a study's real demos.

Builds the run of ``--spec`` / ``--variant`` exactly as a worker does (its demo cache, replay
buffer, normalizer and policy config), takes a batch of its real windows, and times full
training steps (make_train_step: loss, backward, AdamW, EMA) with the critical-point backward
on and off, interleaved in one process (medians). Also prints the share of points that are
critical (the rows the backward touches) on those clouds and on Gaussian noise.

    python bench/encoder_backward.py [--spec specs/quickstart.yaml] [--variant dp3]
        [--threads 1] [--repeats 15]
Writes bench/results/encoder_backward_<variant>.json.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from ablate.plan.runs import plan
from ablate.spec.loading import load_spec
from core_policy.critical_points import frame_max
from core_policy.data import ReplayBuffer
from core_policy.encoders import PointNetEncoder
from core_policy.envs import get_benchmark
from core_policy.train import build_sampler, fit_policy, make_train_step


def _critical_share(policy: torch.nn.Module, clouds: torch.Tensor) -> float:
    """Mean share of a frame's points that are some channel's maximum (obs encoder)."""
    enc = policy.obs_encoder.points
    b, n, p, c = clouds.shape
    pc = policy.normalizer.normalize("point_cloud", clouds).reshape(b * n * p, c)
    with torch.no_grad():
        where = frame_max(enc.mlp[:-1](pc), p)[1]  # (frames, C): each channel's arg max
    return float(np.mean([len(torch.unique(w)) / p for w in where]))


def _set_critical(policy: torch.nn.Module, on: bool) -> None:
    for module in policy.modules():
        if isinstance(module, PointNetEncoder):
            module.critical_backward = on


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--spec", default="specs/quickstart.yaml")
    ap.add_argument("--variant", default="dp3")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--repeats", type=int, default=15)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    runs = [r for r in plan(load_spec(args.spec)) if r.variant == args.variant]
    if not runs:
        sys.exit(f"no run of variant {args.variant!r} in {args.spec}")
    run = runs[0]
    bench = get_benchmark(run.benchmark.name, **run.benchmark.options)
    cache = Path(tempfile.gettempdir()) / "ablate-bench-demos"
    dataset = bench.make_dataset(list(run.tasks), run.data.demos, run.data.seed, cache)
    buffer = ReplayBuffer.load(dataset.path)
    sampler = build_sampler(run.policy, run.train, buffer)
    batch = next(iter(sampler.iterate(run.train.batch_size, np.random.default_rng(0))))
    torch.manual_seed(0)
    policy = fit_policy(run.policy, buffer)
    step = make_train_step(policy, run.train)
    clouds = batch["obs"]["point_cloud"]
    share = {
        "demo clouds": _critical_share(policy, clouds),
        "gaussian noise": _critical_share(policy, torch.randn_like(clouds)),
    }
    times: dict[str, list[float]] = {"autograd": [], "critical": []}
    for i in range(args.repeats + 2):
        for name in times:
            _set_critical(policy, name == "critical")
            t0 = time.perf_counter()
            step(batch)
            if i >= 2:  # warm-up
                times[name].append(time.perf_counter() - t0)
    med = {k: 1e3 * statistics.median(v) for k, v in times.items()}
    print(f"{run.name}: batch {run.train.batch_size}, {run.policy.n_points} points, "
          f"{run.policy.horizon.n_obs} frames, {args.threads} thread(s), median of {args.repeats}")  # fmt: skip
    for k, v in share.items():
        print(f"critical points, {k:<15} {100 * v:5.1f}% of each frame's points")
    print(f"{'backward':<12}{'step ms':>10}")
    for k, v in med.items():
        print(f"{k:<12}{v:>10.1f}")
    ratio = med["autograd"] / med["critical"]
    print(f"speedup {ratio:.3f}x")
    out = {"run": run.name, "threads": args.threads, "repeats": args.repeats,
           "critical_share": share, "step_ms": med, "speedup": ratio}  # fmt: skip
    path = Path(__file__).parent / "results" / f"encoder_backward_{args.variant}.json"
    path.write_text(json.dumps(out, indent=2))
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
