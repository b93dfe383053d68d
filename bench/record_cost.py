"""What rollout recording (eval.record) costs an evaluation, on MetaWorld with MuJoCo's EGL
renderer: the same episodes with and without an EpisodeRecorder, one env, one thread.

    MUJOCO_GL=egl python bench/record_cost.py [--task drawer-open-v3] [--episodes 2] [--steps 150]

The policy is MetaWorld's scripted expert (no torch), so the difference is recording alone:
renderer start-up (once per env), one 128x128 frame every FRAME_EVERY steps, the H.264
encoding and the point-cloud PNG. Also checks that the outcomes are identical. Writes
bench/results/record_cost.json.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import torch

from core_policy.config import EvalConfig
from core_policy.envs.metaworld import ExpertPolicy, MetaWorldBenchmark
from core_policy.evaluate import evaluate
from core_policy.record import FRAME_EVERY, FRAME_SIZE, EpisodeRecorder

ROOT = Path(__file__).resolve().parents[1]


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--task", default="drawer-open-v3")
    ap.add_argument("--episodes", type=int, default=2)
    ap.add_argument("--steps", type=int, default=150)
    args = ap.parse_args()
    torch.set_num_threads(1)
    bench = MetaWorldBenchmark(n_points=512)
    evaluator = bench.make_evaluator(args.task)
    cfg = EvalConfig(episodes=args.episodes, seed=100_000, max_steps=args.steps, n_envs=1)
    expert = ExpertPolicy(args.task)
    evaluate(evaluator, expert, cfg)  # builds the env: not counted on either side
    t0 = time.perf_counter()
    plain = evaluate(evaluator, expert, cfg)
    t_plain = time.perf_counter() - t0
    with tempfile.TemporaryDirectory() as tmp:
        tape = EpisodeRecorder(args.task, args.episodes, Path(tmp))
        t0 = time.perf_counter()
        recorded = evaluate(evaluator, expert, cfg, observer=tape)
        t_rec = time.perf_counter() - t0
        sizes = {p: (Path(tmp) / p).stat().st_size for p in tape.written}
    evaluator.close()
    steps = sum(r.steps for r in plain)
    out = {
        "task": args.task,
        "episodes": args.episodes,
        "env_steps": steps,
        "frame_every": FRAME_EVERY,
        "frame_size": FRAME_SIZE,
        "eval_s": round(t_plain, 2),
        "eval_recorded_s": round(t_rec, 2),
        "recording_s_per_episode": round((t_rec - t_plain) / args.episodes, 2),
        "same_outcomes": plain == recorded,
        "bytes": sizes,
    }
    print(json.dumps(out, indent=1))
    (ROOT / "bench/results").mkdir(parents=True, exist_ok=True)
    (ROOT / "bench/results/record_cost.json").write_text(json.dumps(out, indent=1) + "\n")


if __name__ == "__main__":
    main()
