"""Timing helpers of the device benchmarks (bench/data_throughput.py, bench/gpu_check.py).

Device work is asynchronous on CUDA: every timing synchronises before reading the clock, and
memory is CUDA's allocator statistics (None on a CPU, which has no per-call peak to read).
"""

from __future__ import annotations

import gc
import statistics
import time
from collections.abc import Callable
from typing import Any

import torch


def sync(device: str) -> None:
    """Wait for the device's queued work (a no-op on CPU), so a clock read covers it."""
    if torch.device(device).type == "cuda":
        torch.cuda.synchronize()


def timed(fn: Callable[[], object], device: str, repeats: int, warmup: int) -> float:
    """Median milliseconds of ``fn`` (device work included), after ``warmup`` calls."""
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(repeats):
        sync(device)
        t0 = time.perf_counter()
        fn()
        sync(device)
        times.append(1e3 * (time.perf_counter() - t0))
    return round(statistics.median(times), 3)


def peak_mib(fn: Callable[[], object], device: str) -> dict[str, float] | None:
    """Device memory held before one call of ``fn`` and its peak during it (MiB); None on CPU."""
    if torch.device(device).type != "cuda":
        return None
    sync(device)
    torch.cuda.reset_peak_memory_stats()
    held = torch.cuda.memory_allocated()
    fn()
    sync(device)
    mib = 1 << 20
    return {"held": round(held / mib, 1), "peak": round(torch.cuda.max_memory_allocated() / mib, 1)}


def free(device: str) -> None:
    """Release what dropped models held, so the next measurement's peak is its own."""
    gc.collect()
    if torch.device(device).type == "cuda":
        torch.cuda.empty_cache()


def random_batch(cfg: Any, b: int, device: str) -> dict[str, Any]:
    """A batch in the policy's layout on ``device`` (timing only: values do not matter)."""
    n, h, k = cfg.horizon.n_obs, cfg.horizon.horizon, len(cfg.trend.offsets)
    with torch.device(device):
        return {
            "obs": {"point_cloud": torch.rand(b, n, cfg.n_points, 3),
                    "state": torch.rand(b, n, cfg.state_dim),
                    "task_id": torch.arange(b) % max(cfg.task_embedding.n_tasks, 1)},
            "action": torch.rand(b, h, cfg.action_dim) * 2 - 1,
            "future": torch.rand(b, k, 2, 4),
        }  # fmt: skip
