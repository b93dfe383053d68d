"""Samples/s of the training data path at paper scale, next to the training step's rate.

Is the step waiting for its batches? Measured in one process, on one memory-mapped replay
buffer shaped like RoboTwin2.0 mixed training (50 tasks, 1024 points, 14-d state and action;
bench/replay_memory.py's synthetic writer, 1 demo per task by default), with the
``robotwin_mixed`` policy preset (variant ``ours``) at batch 256:

- the data path alone, three ways: ``plain`` (each batch gathered when asked: the path before
  prefetching, ``iterate_batches(prefetch=0)``), ``thread`` (core_policy.data's background
  thread, 2 batches ahead) and ``workers`` (a torch DataLoader with 2 worker processes over
  the same windows, in the same order);
- the training step alone (``core_policy.train.make_train_step``, one batch already on the
  device);
- the loop (batch, copy to the device, step) with each data path: before (plain) and after
  (thread), and the workers alternative.

    python bench/data_throughput.py [--device cpu|cuda] [--steps 2] [--batches 20] [--tiny]
        [--threads 1] [--out bench/results/data_throughput.json]

On CUDA the batches are pinned and copied with non_blocking=True, as train() does. Absolute
rates depend on the machine and its load; compare the rows of one run.
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import torch

HERE = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(HERE))
sys.path.insert(0, str(HERE / "bench"))

from _device import sync  # noqa: E402

from core_policy.config import PolicyConfig, TrainConfig  # noqa: E402
from core_policy.data import Batch, ReplayBuffer, WindowSampler, iterate_batches  # noqa: E402
from core_policy.train import (  # noqa: E402
    batch_to_device,
    build_sampler,
    fit_policy,
    make_train_step,
)
from core_policy.variants import GUIDANCE_VARIANTS, deep_merge, preset  # noqa: E402
from tests.tiny import tiny_policy  # noqa: E402

MODES = ("plain", "thread", "workers")
PREFETCH = 2  # batches ahead, thread and workers alike
WORKERS = 2
# A policy small enough for CPU smoke runs (tests, --tiny): the paper preset's modules.
TINY_POLICY: dict[str, Any] = tiny_policy(
    {"n_points": 32, "state_dim": 9, "action_dim": 4, "task_embedding": {"n_tasks": 2, "dim": 8}}
)


def policy_config(variant: str, tiny: bool) -> PolicyConfig:
    """``variant`` at the robotwin_mixed preset, or on the tiny sizes (same modules)."""
    diff = GUIDANCE_VARIANTS[variant]
    return preset("robotwin_mixed", deep_merge(TINY_POLICY, diff) if tiny else diff)


def build_replay(directory: Path, tiny: bool, scale: float = 0.02, frames: int = 100) -> Path:
    """A replay buffer at the preset's shapes: tiny (2 tasks, 32 points) or paper-like."""
    from replay_memory import build_dataset

    from core_policy.synthetic import make_synthetic_dataset

    if tiny:
        return make_synthetic_dataset(
            directory / "tiny.zarr", n_episodes=4, length=30, n_points=32, n_tasks=2
        )  # fmt: skip
    return build_dataset(directory / f"robotwin-{scale:g}-{frames}.zarr", scale, frames, 14)


class _Windows(torch.utils.data.Dataset):
    """The sampler's windows for a DataLoader: item = an array of rows, value = that batch."""

    def __init__(self, sampler: WindowSampler) -> None:
        self.sampler = sampler

    def __len__(self) -> int:
        return len(self.sampler)

    def __getitem__(self, rows: np.ndarray) -> Batch:
        return self.sampler.batch(rows)


def batches(
    mode: str, sampler: WindowSampler, batch_size: int, rng: np.random.Generator, pin: bool
) -> Iterator[Batch]:
    """The epoch's batches by data path ``mode``; the same batches in the same order."""
    if mode != "workers":
        prefetch = PREFETCH if mode == "thread" else 0
        return iterate_batches(sampler, batch_size, rng, prefetch=prefetch, pin_memory=pin)
    order = rng.permutation(len(sampler))
    chunks = [order[i : i + batch_size] for i in range(0, len(order), batch_size)]
    loader = torch.utils.data.DataLoader(
        _Windows(sampler), batch_size=None, sampler=chunks, num_workers=WORKERS,
        pin_memory=pin, prefetch_factor=PREFETCH,
    )  # fmt: skip
    return iter(loader)


def _rate(n_samples: int, seconds: float) -> float:
    return round(n_samples / seconds, 1) if seconds > 0 else float("inf")


def data_alone(sampler: WindowSampler, batch_size: int, n: int, device: str) -> dict[str, float]:
    """Samples/s of each data path with nothing else running (copy to the device included)."""
    pin = torch.device(device).type == "cuda"
    b = sampler.buffer
    for name in ("point_cloud", "state", "action", "ee_pose"):  # every mode on a warm page cache
        np.asarray(getattr(b, name)).sum()
    out = {}
    for mode in MODES:
        it = batches(mode, sampler, batch_size, np.random.default_rng(0), pin)
        batch_to_device(next(it), device)  # start-up (thread, worker processes) not counted
        sync(device)
        t0, seen = time.perf_counter(), 0
        for _, batch in zip(range(n), it, strict=False):
            batch_to_device(batch, device)
            seen += len(batch["action"])
        sync(device)
        out[mode] = _rate(seen, time.perf_counter() - t0)
        del it
    return out


def loop(step: Any, sampler: WindowSampler, batch_size: int, steps: int, device: str, mode: str):
    """Samples/s of batch + copy + training step, over ``steps`` steps after one warm-up."""
    pin = torch.device(device).type == "cuda"
    it = batches(mode, sampler, batch_size, np.random.default_rng(1), pin)
    step(batch_to_device(next(it), device))
    sync(device)
    t0, seen = time.perf_counter(), 0
    for _, batch in zip(range(steps), it, strict=False):
        step(batch_to_device(batch, device))
        seen += len(batch["action"])
    sync(device)
    rate = _rate(seen, time.perf_counter() - t0)
    del it
    return rate


def measure(device: str, tiny: bool, steps: int, n_batches: int, workdir: Path) -> dict[str, Any]:
    """The whole comparison on ``device``: the dict this script prints and writes."""
    path = build_replay(workdir, tiny)
    # Map the point clouds as a paper-scale buffer is mapped (any array over 16 MiB here).
    buffer = ReplayBuffer.load(path, mmap_above_bytes=0 if tiny else 16 << 20)
    cfg = policy_config("ours", tiny)
    train_cfg = TrainConfig(batch_size=8 if tiny else 256, warmup_steps=10)
    sampler = build_sampler(cfg, train_cfg, buffer)
    bs = train_cfg.batch_size
    data = data_alone(sampler, bs, n_batches, device)
    with torch.device(device):  # built where it trains: no 1 GB copy of a CPU-built model
        policy = fit_policy(cfg, buffer)
    step = make_train_step(policy, train_cfg, device=device)
    policy.train()
    fixed = batch_to_device(sampler.batch(np.arange(bs) % len(sampler)), device)
    step(fixed)
    sync(device)
    t0 = time.perf_counter()
    for _ in range(steps):
        step(fixed)
    sync(device)
    step_rate = _rate(steps * bs, time.perf_counter() - t0)
    loops = {mode: loop(step, sampler, bs, steps, device, mode) for mode in MODES}
    mapped = not buffer.point_cloud.flags.writeable  # a read-only map, not a private copy
    return {
        "device": device,
        "gpu": torch.cuda.get_device_name() if torch.device(device).type == "cuda" else None,
        "config": {"preset": "robotwin_mixed" + (" (tiny sizes)" if tiny else ""),
                   "variant": "ours", "batch": bs, "points": cfg.n_points,
                   "frames": len(buffer.action), "point_cloud_memory_mapped": mapped,
                   "steps": steps, "data_batches": n_batches, "prefetch": PREFETCH,
                   "workers": WORKERS, "torch_threads": torch.get_num_threads()},
        "data_samples_per_s": data,
        "step_samples_per_s": step_rate,
        "loop_samples_per_s": loops,
        "before_after": {"before": loops["plain"], "after": loops["thread"],
                         "ratio": round(loops["thread"] / loops["plain"], 3)},
    }  # fmt: skip


def print_table(result: dict[str, Any]) -> None:
    c = result["config"]
    print(f"{result['device']} ({result['gpu'] or platform.processor() or 'cpu'}), "
          f"{c['preset']}, batch {c['batch']}, {c['points']} points, {c['frames']:,} frames "
          f"(mapped: {c['point_cloud_memory_mapped']}), {c['torch_threads']} torch threads")  # fmt: skip
    print(f"{'samples/s':<34}" + "".join(f"{m:>12}" for m in MODES))
    d, lo = result["data_samples_per_s"], result["loop_samples_per_s"]
    print(f"{'data path alone':<34}" + "".join(f"{d[m]:>12,.1f}" for m in MODES))
    print(f"{'batch + copy + step (the loop)':<34}" + "".join(f"{lo[m]:>12,.1f}" for m in MODES))
    print(f"{'training step alone':<34}{result['step_samples_per_s']:>12,.1f}")
    ba = result["before_after"]
    print(f"loop before (plain) {ba['before']:,.1f} -> after (thread) {ba['after']:,.1f} "
          f"samples/s: x{ba['ratio']}")  # fmt: skip


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    ap.add_argument("--steps", type=int, default=2, help="timed training steps per loop")
    ap.add_argument("--batches", type=int, default=20, help="timed batches of the data alone")
    ap.add_argument("--tiny", action="store_true", help="tiny sizes (a smoke run)")
    ap.add_argument("--threads", type=int, default=1, help="torch threads (CPU step)")
    ap.add_argument("--out", type=Path, default=HERE / "bench" / "results" / "data_throughput.json")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    with tempfile.TemporaryDirectory() as tmp:
        result = measure(args.device, args.tiny, args.steps, args.batches, Path(tmp))
    print_table(result)
    result["command"] = " ".join(["python", *sys.argv])
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=2))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
