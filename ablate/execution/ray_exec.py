"""The Ray side of the scheduler: launch runs as tasks, stream their events, collect results.

Each run is one Ray task requesting the spec's CPUs/GPUs. Workers never touch MLflow: their
events go fire-and-forget to a tiny actor that the driver drains between ``ray.wait`` polls and
hands to the :class:`~ablate.execution.run_recorder.RunRecorder`, which writes the record.
Which run starts next and whether it fits: :mod:`ablate.execution.placement`.

Run state (checkpoints, journals) lives in the work directory's storage
(:mod:`ablate.storage`): a task gets its run's storage location, never a path on the driver's
disk, so a retry may land on any node and still resume from the last checkpoint.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable
from typing import Any

from ablate.execution.failures import INFRA_RETRIES, describe, is_infrastructure
from ablate.execution.outcome import Outcome
from ablate.execution.placement import fits, launch_order, needs, resources
from ablate.execution.ray_init import init_ray, raise_if_terminated
from ablate.execution.remote import Sink, execute_remote, prepare_remote
from ablate.execution.run_recorder import RunItem, RunRecorder
from ablate.execution.worker import RunResult
from ablate.plan.runs import RunSpec
from ablate.workdir import Workdir

# Called as hook(run, attempt) -> extra Ray task options (e.g. {"resources": {"gpu_a100": 1}})
# at each launch. Nothing in ablate registers one: it is the seam through which the cluster
# test pins a run's first attempt to a node (tests/ablate/execution/test_cluster_storage.py).
AttemptHook = Callable[[RunSpec, int], dict[str, Any]]
ATTEMPT_HOOKS: list[AttemptHook] = []


class RayExecutor:
    """Trains a set of run keys on Ray; the caller owns the study-level MLflow state."""

    def __init__(self, workdir: Workdir, recorder: RunRecorder, address: str | None = None) -> None:
        self.workdir, self.recorder, self.address = workdir, recorder, address
        self.progress, self.monitor = recorder.progress, recorder.monitor

    def execute(
        self, todo: list[list[RunSpec]], max_parallel: int | None = None, retries: int = 0
    ) -> list[Outcome]:
        import ray
        from ray.util.scheduling_strategies import NodeAffinitySchedulingStrategy

        started = init_ray(self.address)
        try:
            # The sink stays on the driver's node: losing another node must not lose events.
            # Hard affinity: the driver's node lives as long as the driver, and a soft one was
            # seen placed on another node of the same host.
            here = NodeAffinitySchedulingStrategy(
                ray.get_runtime_context().get_node_id(), soft=False
            )
            # Restarted if killed (Ray's memory monitor picks actors too); the events it held
            # are replayed from each run's journal when the run finishes (``RunRecorder.finished``).
            self.sink = ray.remote(
                num_cpus=0, scheduling_strategy=here, max_restarts=-1, max_task_retries=-1
            )(Sink).remote()
            self.task = ray.remote(max_retries=0)(execute_remote)
            # Building demos is idempotent (digest-keyed cache): a lost worker or node retries it.
            prepare = ray.remote(max_retries=INFRA_RETRIES)(prepare_remote)
            # One dataset task per distinct demo request. Runs are launched by the driver once
            # their data is ready, not given the ref as an argument: Ray then pipelines all
            # tasks that share it onto a single worker, one after the other.
            self.data_refs: dict[str, Any] = {}
            self.data_cpus: dict[str, float] = {}
            self.data_state: dict[str, tuple[bool, str]] = {}
            for group in todo:
                lead = group[0]
                if lead.dataset_digest not in self.data_refs:
                    opts = {"num_cpus": lead.resources.cpus, "num_gpus": 0}
                    ref = prepare.options(**opts).remote(lead, str(self.workdir.data_dir))
                    self.data_refs[lead.dataset_digest] = ref
                    self.data_cpus[lead.dataset_digest] = float(lead.resources.cpus)
            return self._loop(deque(RunItem(g) for g in launch_order(todo)), max_parallel, retries)
        finally:
            if started:
                ray.shutdown()

    # ------------------------------------------------------------------ main loop
    def _loop(
        self, pending: deque[RunItem], max_parallel: int | None, retries: int
    ) -> list[Outcome]:
        import ray

        active: dict[Any, RunItem] = {}
        outcomes: list[Outcome] = []
        try:
            while pending or active:
                raise_if_terminated()  # SIGTERM: stop here, between two tracking writes
                capacity = resources(ray.cluster_resources())
                for item in list(pending):
                    if max_parallel and len(active) >= max_parallel:
                        break
                    data = self._data_ready(item.run.dataset_digest)
                    if data is None:
                        continue
                    if data[0] and not fits(needs(item.run), self._busy(active), capacity):
                        continue  # queued here, not in Ray: the next free slot takes the costliest
                    pending.remove(item)
                    if data[0]:
                        active[self._launch(item)] = item
                    else:  # the demos could not be built: every run needing them fails
                        outcomes += self.recorder.failed(item, data[1])
                waiting = [r for d, r in self.data_refs.items() if d not in self.data_state]
                refs = list(active) + waiting
                done = ray.wait(refs, num_returns=1, timeout=0.25)[0] if refs else []
                self._drain(active)
                outcomes += self._stop_requested(active)
                for ref in [r for r in done if r in active]:
                    item = active.pop(ref)
                    try:
                        result: RunResult = ray.get(ref)
                    except Exception as e:  # the task raised, or its worker died
                        error = describe(e)
                        machine = is_infrastructure(e) and item.infra_retries < INFRA_RETRIES
                        if machine or item.attempt - item.infra_retries <= retries:
                            why = "retry (machine failure)" if machine else "retry"
                            self.progress.note(item.run, why, error.splitlines()[0][:160])
                            item.errors.append(error)
                            item.attempt += 1
                            item.infra_retries += machine
                            pending.appendleft(item)
                        else:
                            outcomes += self.recorder.failed(item, error)
                        continue
                    outcomes += self.recorder.finished(item, result)
        except BaseException:  # Ctrl-C or a driver error: stop the workers, record KILLED
            for ref, item in active.items():
                ray.cancel(ref, force=True)
                self.recorder.killed(item)
            raise
        return outcomes

    def _busy(self, active: dict[Any, RunItem]) -> tuple[float, float]:
        """(CPUs, GPUs) held by this study's running runs and dataset tasks."""
        held = [needs(item.run) for item in active.values()]
        held += [(cpus, 0.0) for d, cpus in self.data_cpus.items() if d not in self.data_state]
        return sum(c for c, _ in held), sum(g for _, g in held)

    def _data_ready(self, digest: str) -> tuple[bool, str] | None:
        """None while the dataset task runs; then (ok, path or error)."""
        import ray

        if digest not in self.data_state:
            ref = self.data_refs[digest]
            if not ray.wait([ref], timeout=0)[0]:
                return None
            try:
                self.data_state[digest] = (True, ray.get(ref))
            except Exception as e:
                self.data_state[digest] = (False, "building the dataset failed: " + describe(e))
        return self.data_state[digest]

    def _launch(self, item: RunItem) -> Any:
        run = item.run
        options: dict[str, Any] = {}
        for hook in ATTEMPT_HOOKS:
            options.update(hook(run, item.attempt))
        return self.task.options(
            num_cpus=run.resources.cpus, num_gpus=run.resources.gpus, name=run.name, **options
        ).remote(run, self.workdir.run_location(run.run_key), str(self.workdir.data_dir), self.sink)

    # ------------------------------------------------------------------ events
    def _drain(self, active: dict[Any, RunItem]) -> None:
        import ray

        by_key = {item.run.run_key: item for item in active.values()}
        try:
            events = ray.get(self.sink.drain.remote())
        except ray.exceptions.RayError as e:  # the actor is restarting; journals keep the events
            self.progress.line(f"event actor lost ({type(e).__name__}); it restarts")
            return
        for event in events:
            item = by_key.get(event.get("run_key", ""))
            if item is not None:
                self.recorder.handle(item, event)

    # ------------------------------------------------------------------ endings
    def _stop_requested(self, active: dict[Any, RunItem]) -> list[Outcome]:
        """Cancel the runs the monitor gave up on: KILLED, tagged pruned, not retried."""
        import ray

        if self.monitor is None:
            return []
        out: list[Outcome] = []
        for ref, item in list(active.items()):
            if self.monitor.should_stop(item.run):
                ray.cancel(ref, force=True)
                del active[ref]
                out += self.recorder.pruned(item)
        return out
