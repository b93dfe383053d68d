"""The workload behind ``ablate plan SPEC --design``'s cost estimate, per planned run: its
optimizer steps (epochs x batches over its training windows, counted from the demo cache or the
benchmark's expert-length table, as the clipped-target fractions are: planning never generates
demos) and its evaluation cycles, keyed by the shapes a rate is measured for
(:func:`train_shape`, :func:`eval_shape`). Pure except for reading episode lengths.
"""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ablate.design.cost import RunWork
from ablate.plan.runs import RunSpec
from ablate.spec.models import BenchmarkSpec, DataSpec, EvalProtocol
from core_policy.config import PolicyConfig, TrainConfig
from core_policy.digest import sha256_of

Lengths = dict[tuple[str, tuple[str, ...], int, int, str], list[int] | None]


@dataclass(frozen=True)
class MeasuredRun:
    """A FINISHED trained run's logged timing with the identity (config) it trained."""

    run_key: str
    identity: dict[str, Any]  # what the run key hashes (RunSpec.identity), from its params
    train_s: float  # of the attempt that finished (time/train_s)
    eval_s: float
    resumed_from_epoch: int = 0
    cpus: float | None = None  # None: not recorded (runs before ablate.cpus); 1 is assumed


@dataclass(frozen=True)
class Shaped:
    """What a planned or measured run computes, with the configs calibration needs."""

    work: RunWork
    policy: PolicyConfig
    train: TrainConfig
    benchmark: BenchmarkSpec
    tasks: tuple[str, ...]
    eval_seed: int
    gpus: float = 0.0


def cores() -> int:
    """CPUs this process may use (Ray counts the same)."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1


def train_shape(policy: PolicyConfig, train: TrainConfig) -> str:
    """Training shape: what a step's time depends on (not lr, seeds, epochs or offsets' data)."""
    sizes = {k: getattr(train, k) for k in ("batch_size", "bf16", "use_ema", "grad_clip")}
    return sha256_of({"policy": policy.model_dump(mode="json"), "train": sizes})


def eval_shape(
    shape: str, batch: int, threads: int, bench: BenchmarkSpec, tasks: Sequence[str]
) -> str:
    """Evaluation shape: the policy call at a batch of envs, and the tasks' simulators."""
    return sha256_of(
        {
            "shape": shape,
            "batch": batch,
            "threads": threads,
            "benchmark": bench.model_dump(mode="json"),
            "tasks": sorted(tasks),
        }
    )


def episode_lengths(
    bench: BenchmarkSpec, tasks: Sequence[str], data: DataSpec, data_dir: Path, memo: Lengths
) -> list[int] | None:
    """The demos' episode lengths (cache or table), None when the benchmark cannot say."""
    from core_policy.envs import get_benchmark

    key = (bench.name, tuple(tasks), data.demos, data.seed, sha256_of(bench.options))
    if key not in memo:
        adapter = get_benchmark(bench.name, **bench.options)
        lengths = getattr(adapter, "episode_lengths", None)
        found = lengths(list(tasks), data.demos, data.seed, data_dir) if lengths else None
        memo[key] = None if found is None else list(found[0])
    return memo[key]


def shaped(
    run_key: str,
    slot: str,
    policy: PolicyConfig,
    train: TrainConfig,
    eval_: EvalProtocol,
    bench: BenchmarkSpec,
    tasks: Sequence[str],
    cpus: float,
    lengths: list[int],
    cached: bool,
    gpus: float = 0.0,
) -> Shaped:
    """A run's workload (see the module docstring) from its configs and its demos' lengths."""
    from core_policy.data import window_indices

    h = policy.horizon
    windows = sum(
        len(window_indices(n, h.n_obs, h.horizon, h.n_action, [0], train.anchor_stride)[0])
        for n in lengths
    )
    threads = max(1, int(cpus))
    shape = train_shape(policy, train)
    batch = max(1, min(eval_.n_envs, eval_.episodes))
    work = RunWork(
        run_key=run_key,
        slot=slot,
        shape=shape,
        eval_shape=eval_shape(shape, batch, threads, bench, tasks),
        cpus=cpus,
        threads=threads,
        train_steps=train.epochs * math.ceil(windows / train.batch_size),
        eval_units=len(eval_.eval_epochs(train.epochs)) * len(tasks) * len(eval_.seeds),
        episodes=eval_.episodes,
        n_envs=eval_.n_envs,
        cycles_per_batch=math.ceil(eval_.max_steps / h.n_action),
        cached=cached,
    )
    return Shaped(work, policy, train, bench, tuple(tasks), eval_.seeds[0], gpus)


def planned_work(
    runs: list[RunSpec], data_dir: Path, finished: set[str], memo: Lengths | None = None
) -> list[Shaped] | None:
    """Every planned run's workload; None when the benchmark knows no episode lengths."""
    memo = {} if memo is None else memo
    out = []
    for r in runs:
        lengths = episode_lengths(r.benchmark, r.tasks, r.data, data_dir, memo)
        if lengths is None:
            return None
        out.append(
            shaped(
                r.run_key,
                f"{r.variant}/{r.task}",
                r.policy,
                r.train,
                r.eval,
                r.benchmark,
                r.tasks,
                r.resources.cpus,
                lengths,
                r.run_key in finished,
                r.resources.gpus,
            )
        )
    return out


def measured_work(m: MeasuredRun, data_dir: Path, memo: Lengths) -> Shaped | None:
    """The workload a finished run's own config implies (None if it no longer validates, e.g.
    a run of an older config schema, or its demos' lengths are unknown)."""
    ident = m.identity
    try:
        policy = PolicyConfig.model_validate(ident["policy"])
        train = TrainConfig.model_validate(ident["train"])
        eval_ = EvalProtocol.model_validate(ident["eval"])
        bench = BenchmarkSpec.model_validate(ident["benchmark"])
        data = DataSpec.model_validate(ident["data"])
        tasks = tuple(ident["tasks"])
    except (KeyError, TypeError, ValueError):
        return None
    lengths = episode_lengths(bench, tasks, data, data_dir, memo)
    if lengths is None:
        return None
    return shaped(m.run_key, "", policy, train, eval_, bench, tasks, m.cpus or 1.0, lengths, True)
