"""Benchmark adapters. `get_benchmark(name, **options)` is the only entry point the orchestrator
needs; "metaworld" (embedded, simulated), "zarr" (dataset-only) and "gym" (a registered gymnasium
id with a point-cloud function, gym_door.py) are built in, and any installed package adds its own
through the "ablate.benchmarks" entry-point group (base.py). `as_gym(benchmark, task, seed)` is
the way out: any benchmark's episode env as a gymnasium.Env."""

from typing import Any

from core_policy.envs.base import (
    ENTRY_POINT_GROUP,
    Benchmark,
    BenchmarkPluginError,
    DatasetRef,
    benchmark_names,
    benchmark_source,
    dataset_digest,
    get_benchmark,
    register_benchmark,
)
from core_policy.envs.metaworld_tasks import (
    CATEGORY_ORDER,
    DIFFICULTY,
    GOAL_NOT_IN_CLOUD,
    QUICKSTART_TASKS,
)


def as_gym(benchmark: Any, task: str, seed: int = 0, **kwargs: Any) -> Any:
    """`benchmark`'s episode env of `task` as a gymnasium.Env (core_policy.envs.gym_door)."""
    from core_policy.envs.gym_door import as_gym as door

    return door(benchmark, task, seed, **kwargs)


__all__ = [
    "CATEGORY_ORDER",
    "DIFFICULTY",
    "ENTRY_POINT_GROUP",
    "GOAL_NOT_IN_CLOUD",
    "QUICKSTART_TASKS",
    "Benchmark",
    "BenchmarkPluginError",
    "DatasetRef",
    "as_gym",
    "benchmark_names",
    "benchmark_source",
    "dataset_digest",
    "get_benchmark",
    "register_benchmark",
]
