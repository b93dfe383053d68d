"""What runs inside Ray's worker processes: a run's task, a dataset's task, the event sink.

Ray ships these by reference, so every worker process imports this module: it imports nothing
of the driver's side (no MLflow, no tracking, no spec loading), which keeps a new worker's
start-up to Ray, the worker and what the run itself needs.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from ablate.execution.worker import RunResult
    from ablate.plan.runs import RunSpec


def execute_remote(run: RunSpec, run_dir: str, cache_dir: str, sink: Any) -> RunResult:
    """Body of the Ray task: ``run_one`` with events forwarded to the driver's sink actor.

    Events are sent fire-and-forget: a blocking ``ray.get`` inside a task makes Ray lend the
    task's CPU to another task meanwhile, which starts extra worker processes and runs more
    trainings than there are CPUs. Calls from one caller to an actor execute in order, so one
    blocking call at the end guarantees every event arrived before the result does.
    """
    import ray

    from ablate.execution.worker import run_device, run_one

    cpus = max(1, int(run.resources.cpus))
    try:
        device = run_device(run.resources.gpus)
        return run_one(
            run,
            run_dir=run_dir,
            cache_dir=Path(cache_dir),
            cpus=cpus,
            device=device,
            emit=sink.put.remote,
        )
    finally:
        ray.get(sink.put.remote({"type": "flushed", "run_key": run.run_key}))


def prepare_remote(run: RunSpec, cache_dir: str) -> str:
    """Build (or find) one dataset once, before the runs that share it start."""
    from ablate.execution.run_state import node_cache
    from core_policy.envs import get_benchmark

    bench = get_benchmark(run.benchmark.name, **run.benchmark.options)
    ref = bench.make_dataset(
        list(run.tasks), run.data.demos, run.data.seed, node_cache(cache_dir), progress=False
    )
    return str(ref.path)


class Sink:
    """Ray actor holding streamed events until the driver drains them."""

    def __init__(self) -> None:
        self.events: list[dict[str, Any]] = []

    def put(self, event: dict[str, Any]) -> None:
        self.events.append(event)

    def drain(self) -> list[dict[str, Any]]:
        out, self.events = self.events, []
        return out
