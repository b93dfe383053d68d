"""Orchestration overhead: Ray/MLflow start-up, per-run scheduling cost, cached re-runs, and the
parallel efficiency of 2 runs on 2 CPUs versus one after the other.

    python bench/scheduler_overhead.py [--epochs 6] [--out bench/results/scheduler_overhead.json]

Every measurement trains real (tiny) MetaWorld runs through ``ablate.scheduler.run_study``.
"Overhead per run" is the study's wall time minus the time spent inside ``run_one`` (measured by
the worker), divided by the number of runs, for sequential execution (max_parallel=1), where
nothing overlaps. Not a test: numbers depend on the machine and its load.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shutil
import tempfile
import time
from pathlib import Path
from typing import Any

import yaml

STUDY: dict[str, Any] = {
    "benchmark": {
        "name": "metaworld",
        "options": {
            "n_points": 64,
            "point_cloud": {"width": 48, "height": 48},
            "max_demo_steps": 150,
        },
    },
    "tasks": ["drawer-open-v3"],
    "policy": {
        "unet": {"down_dims": [32, 64, 128]},
        "trend": {"offsets": [2, 4]},
    },
    "train": {"batch_size": 32, "warmup_steps": 5},
    "data": {"demos": 2},
    "eval": {"episodes": 1, "max_steps": 40, "n_envs": 1},
    "variants": [
        {"name": "dp3", "diff": {"policy": {"trend": {"enabled": False}}}},
        {"name": "ours"},
    ],
}


def _spec(tmp: Path, name: str, epochs: int, seeds: list[int]):
    from ablate.spec.loading import load_spec

    raw = {**STUDY, "name": name, "seeds": seeds}
    raw["train"] = {**raw["train"], "epochs": epochs}
    raw["eval"] = {**raw["eval"], "every_epochs": epochs}
    path = tmp / f"{name}.yaml"
    path.write_text(yaml.safe_dump(raw))
    return load_spec(path)


def _workdir(tmp: Path, name: str, cache: Path):
    from ablate.workdir import Workdir

    root = tmp / name
    root.mkdir()
    (root / "data").symlink_to(cache, target_is_directory=True)
    return Workdir.resolve(root)


def _timed_study(spec, workdir, max_parallel: int) -> dict[str, float]:
    from ablate.execution.scheduler import run_study
    from ablate.plan.runs import plan

    runs = plan(spec)
    t0 = time.perf_counter()
    out = run_study(spec, runs, workdir, max_parallel=max_parallel)
    wall = time.perf_counter() - t0
    assert out.ok, [o.detail for o in out.outcomes]
    worker = sum(o.seconds for o in out.outcomes)
    return {"wall_s": wall, "runs": len(runs), "worker_s": worker}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--epochs", type=int, default=6)
    parser.add_argument("--out", type=Path, default=Path("bench/results/scheduler_overhead.json"))
    args = parser.parse_args()

    import ray

    from ablate.execution.ray_init import init_ray
    from ablate.workdir import Workdir

    tmp = Path(tempfile.mkdtemp(prefix="ablate-bench-"))
    cache = tmp / "cache"
    cache.mkdir()
    results: dict[str, Any] = {
        "machine": platform.node(),
        "cpus": os.cpu_count(),
        "epochs": args.epochs,
    }
    try:
        t0 = time.perf_counter()
        init_ray(None)
        results["ray_init_s"] = time.perf_counter() - t0

        # Warm-up: builds the demo cache, starts and imports Ray workers, creates a store.
        t0 = time.perf_counter()
        warm = _timed_study(_spec(tmp, "warmup", 1, [0]), _workdir(tmp, "warmup", cache), 2)
        results["first_study_s"] = time.perf_counter() - t0
        results["warmup"] = warm

        spec = _spec(tmp, "par", args.epochs, [1])
        seq = _timed_study(spec, _workdir(tmp, "sequential", cache), max_parallel=1)
        par = _timed_study(spec, _workdir(tmp, "parallel", cache), max_parallel=2)
        results["sequential"] = seq
        results["parallel"] = par
        results["speedup_2_on_2"] = seq["wall_s"] / par["wall_s"]
        results["parallel_efficiency"] = results["speedup_2_on_2"] / 2
        results["overhead_per_run_s"] = (seq["wall_s"] - seq["worker_s"]) / seq["runs"]

        t0 = time.perf_counter()
        cached = _timed_study(spec, Workdir.resolve(tmp / "parallel"), max_parallel=2)
        results["cached_rerun_s"] = time.perf_counter() - t0
        results["cached"] = cached
    finally:
        ray.shutdown()
        shutil.rmtree(tmp, ignore_errors=True)

    rows = [
        ("ray.init (local, quiet)", results["ray_init_s"]),
        ("first study (demos, worker start, store)", results["first_study_s"]),
        (f"2 runs sequential ({args.epochs} epochs)", seq["wall_s"]),
        (f"2 runs parallel on 2 CPUs ({args.epochs} epochs)", par["wall_s"]),
        ("time inside run_one, sequential (sum)", seq["worker_s"]),
        ("time inside run_one, parallel (sum)", par["worker_s"]),
        ("scheduling overhead per run (sequential)", results["overhead_per_run_s"]),
        ("cached re-run of the 2-run study", results["cached_rerun_s"]),
    ]
    print(f"{'measurement':<48}{'seconds':>10}")
    for name, value in rows:
        print(f"{name:<48}{value:>10.2f}")
    print(f"{'speedup 2 runs on 2 CPUs':<48}{results['speedup_2_on_2']:>10.2f}")
    print(f"{'parallel efficiency':<48}{results['parallel_efficiency']:>10.2f}")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(results, indent=2))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
