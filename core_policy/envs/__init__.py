"""Benchmark adapters. `get_benchmark(name, **options)` is the only entry point the orchestrator
needs; "metaworld" (embedded, simulated) and "zarr" (dataset-only) are built in, and any installed
package adds its own through the "ablate.benchmarks" entry-point group (base.py)."""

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

__all__ = [
    "CATEGORY_ORDER",
    "DIFFICULTY",
    "ENTRY_POINT_GROUP",
    "GOAL_NOT_IN_CLOUD",
    "QUICKSTART_TASKS",
    "Benchmark",
    "BenchmarkPluginError",
    "DatasetRef",
    "benchmark_names",
    "benchmark_source",
    "dataset_digest",
    "get_benchmark",
    "register_benchmark",
]
