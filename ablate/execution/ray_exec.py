"""The Ray side of the scheduler: launch runs as tasks, stream their events, collect results.

Each run is one Ray task requesting the spec's CPUs/GPUs. Workers never touch MLflow: their
events go fire-and-forget to a tiny actor that the driver drains between ``ray.wait`` polls and
hands to the :class:`~ablate.tracking.Tracker`. The MLflow child run is created when a worker
actually starts (a run queued behind busy CPUs is not shown as RUNNING).

Run state (checkpoints, journals) lives in the work directory's storage
(:mod:`ablate.storage`): a task gets its run's storage location, never a path on the driver's
disk, so a retry may land on any node and still resume from the last checkpoint.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Protocol

from ablate import vocab
from ablate.execution.failures import INFRA_RETRIES, is_infrastructure, stored_events
from ablate.execution.outcome import Outcome, slot_of
from ablate.execution.progress import StudyProgress
from ablate.execution.ray_init import init_ray, raise_if_terminated
from ablate.execution.remote import Sink, execute_remote, prepare_remote
from ablate.execution.worker import RunResult
from ablate.plan.runs import RunSpec
from ablate.tracking.tracker import CheckpointMissingError, Tracker
from ablate.workdir import Workdir

# Called as hook(run, attempt) -> extra Ray task options (e.g. {"resources": {"gpu_a100": 1}})
# at each launch. Nothing in ablate registers one: it is the seam through which the cluster
# test pins a run's first attempt to a node (tests/ablate/execution/test_cluster_storage.py).
AttemptHook = Callable[[RunSpec, int], dict[str, Any]]
ATTEMPT_HOOKS: list[AttemptHook] = []


class RunMonitor(Protocol):
    """Watches evaluations as they stream in and may stop runs early (e.g. Optuna pruning)."""

    def on_eval(self, run: RunSpec, epoch: int, success: float) -> None: ...

    def should_stop(self, run: RunSpec) -> bool: ...


@dataclass
class _Item:
    """A run key to train: its leader RunSpec and same-key runs that copy the leader's result."""

    group: list[RunSpec]
    attempt: int = 1
    mlflow_run_id: str | None = None
    resumed_tagged: bool = False
    errors: list[str] = field(default_factory=list)
    infra_retries: int = 0  # relaunches after machine failures (ablate.execution.failures)

    @property
    def run(self) -> RunSpec:
        return self.group[0]


class RayExecutor:
    """Trains a set of run keys on Ray; the caller owns the study-level MLflow state."""

    def __init__(
        self, workdir: Workdir, tracker: Tracker, exp_id: str, parent_id: str,
        existing: dict[tuple, Any], progress: StudyProgress, address: str | None = None,
        monitor: RunMonitor | None = None,
    ) -> None:  # fmt: skip
        self.workdir, self.tracker, self.progress = workdir, tracker, progress
        self.exp_id, self.parent_id, self.existing = exp_id, parent_id, existing
        self.address, self.monitor = address, monitor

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
            # are replayed from each run's journal when the run finishes (``_finished``).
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
            return self._loop(deque(_Item(g) for g in launch_order(todo)), max_parallel, retries)
        finally:
            if started:
                ray.shutdown()

    # ------------------------------------------------------------------ main loop
    def _loop(self, pending: deque[_Item], max_parallel: int | None, retries: int) -> list[Outcome]:
        import ray

        active: dict[Any, _Item] = {}
        outcomes: list[Outcome] = []
        try:
            while pending or active:
                raise_if_terminated()  # SIGTERM: stop here, between two tracking writes
                capacity = _resources(ray.cluster_resources())
                for item in list(pending):
                    if max_parallel and len(active) >= max_parallel:
                        break
                    data = self._data_ready(item.run.dataset_digest)
                    if data is None:
                        continue
                    if data[0] and not fits(_needs(item.run), self._busy(active), capacity):
                        continue  # queued here, not in Ray: the next free slot takes the costliest
                    pending.remove(item)
                    if data[0]:
                        active[self._launch(item)] = item
                    else:  # the demos could not be built: every run needing them fails
                        outcomes += self._failed(item, data[1])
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
                            outcomes += self._failed(item, error)
                        continue
                    outcomes += self._finished(item, result)
        except BaseException:  # Ctrl-C or a driver error: stop the workers, record KILLED
            for ref, item in active.items():
                ray.cancel(ref, force=True)
                if item.mlflow_run_id is not None:
                    self.tracker.fail_run(item.mlflow_run_id, "interrupted", status="KILLED")
                self.progress.note(item.run, "killed")
            raise
        return outcomes

    def _busy(self, active: dict[Any, _Item]) -> tuple[float, float]:
        """(CPUs, GPUs) held by this study's running runs and dataset tasks."""
        held = [_needs(item.run) for item in active.values()]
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

    def _launch(self, item: _Item) -> Any:
        run = item.run
        options: dict[str, Any] = {}
        for hook in ATTEMPT_HOOKS:
            options.update(hook(run, item.attempt))
        return self.task.options(
            num_cpus=run.resources.cpus, num_gpus=run.resources.gpus, name=run.name, **options
        ).remote(
            run, self.workdir.run_location(run.run_key), str(self.workdir.data_dir), self.sink
        )  # fmt: skip

    def _ensure_run(self, item: _Item) -> str:
        """The MLflow child run of ``item`` (created, or re-opened when interrupted before)."""
        if item.mlflow_run_id is None:
            slot = self.existing.get(slot_of(item.run))
            item.mlflow_run_id = self.tracker.start_run(
                self.exp_id, self.parent_id, item.run, slot, item.attempt
            )
        else:
            self.tracker.note_attempt(item.mlflow_run_id, item.attempt)
        return item.mlflow_run_id

    # ------------------------------------------------------------------ events
    def _drain(self, active: dict[Any, _Item]) -> None:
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
                self._handle(item, event)

    def _handle(self, item: _Item, event: dict[str, Any]) -> None:
        kind = event.get("type")
        if kind == "started":
            run_id = self._ensure_run(item)
            env = event.get("environment") or {}
            self.tracker.set_tags(
                run_id, {vocab.TAG_ENV_PREFIX + k: str(v) for k, v in env.items()}
            )
            self.progress.started(item.run)
            return
        run_id = item.mlflow_run_id
        if run_id is None:
            return
        if kind == "train":
            self.tracker.log_metrics(run_id, event["metrics"], event["step"])
            if event.get("resumed_from") and not item.resumed_tagged:
                self.tracker.set_tags(run_id, {vocab.TAG_RESUMED_FROM: str(event["resumed_from"])})
                item.resumed_tagged = True
            loss = event["metrics"].get("loss")
            self.progress.update(item.run.run_key, epoch=event["step"], loss=loss)
        elif kind == "recovered":  # a damaged checkpoint was set aside (worker's run state)
            self.tracker.set_tags(run_id, {vocab.TAG_CHECKPOINT_RECOVERY: event["note"]})
            self.progress.note(item.run, "recovered", event["note"])
        elif kind == "eval":
            self.tracker.log_eval(
                run_id, event["step"], event["success"], event["episodes"], event["rows"]
            )
            if event.get("mechanism"):  # what each part does (ablate.execution.mechanism)
                self.tracker.log_mechanism(run_id, event["mechanism"], event["step"])
            self.progress.update(item.run.run_key, success=event["mean"])
            if event.get("media"):  # rollout videos the worker recorded (eval.record)
                from ablate.tracking.rollouts import log_rollouts

                log_rollouts(self.tracker.client, run_id, event["media"])
            if self.monitor is not None:
                self.monitor.on_eval(item.run, int(event["step"]), float(event["mean"]))

    # ------------------------------------------------------------------ endings
    def _stop_requested(self, active: dict[Any, _Item]) -> list[Outcome]:
        """Cancel the runs the monitor gave up on: KILLED, tagged pruned, not retried."""
        import ray

        if self.monitor is None:
            return []
        out: list[Outcome] = []
        for ref, item in list(active.items()):
            if not self.monitor.should_stop(item.run):
                continue
            ray.cancel(ref, force=True)
            del active[ref]
            run_id = self._ensure_run(item) if item.mlflow_run_id is None else item.mlflow_run_id
            self.tracker.set_tags(run_id, {vocab.TAG_PRUNED: "true"})
            self.tracker.fail_run(run_id, "stopped early (pruned)", status="KILLED")
            self.progress.note(item.run, "pruned")
            out += [
                Outcome(run, "pruned", run_id if run is item.run else None) for run in item.group
            ]
        return out

    def _finished(self, item: _Item, result: RunResult) -> list[Outcome]:
        run_id = self._ensure_run(item) if item.mlflow_run_id is None else item.mlflow_run_id
        for event in stored_events(self.workdir.run_location(item.run.run_key)):
            self._handle(item, {**event, "media": None})  # idempotent: only what was lost
        phases = {f"{vocab.METRIC_PHASE_PREFIX}{k}_s": v for k, v in result.phase_s.items()}
        attempts = result.attempt_s or [result.duration_s]  # every attempt's, this one last
        self.tracker.log_metrics(run_id, {**phases, vocab.METRIC_RUN_SECONDS: sum(attempts)}, 0)
        for n, seconds in enumerate(attempts, start=1):
            self.tracker.log_metrics(run_id, {vocab.METRIC_ATTEMPT_SECONDS: seconds}, n)
        try:
            self.tracker.finish_run(
                run_id, result.checkpoint, result.resumed_from_epoch, result.host
            )
        except CheckpointMissingError as e:
            return self._failed(item, f"{type(e).__name__}: {e}")
        detail = f"{result.duration_s:.0f}s"
        if result.resumed_from_epoch:
            detail += f", resumed from epoch {result.resumed_from_epoch}"
        self.progress.note(item.run, "finished", detail)
        out = [Outcome(item.run, "finished", run_id, detail, result.duration_s)]
        source = self.tracker.client.get_run(run_id)
        for follower in item.group[1:]:
            slot = self.existing.get(slot_of(follower))
            copy_id = self.tracker.copy_run(self.exp_id, self.parent_id, follower, source, slot)
            self.progress.note(follower, "cached", f"same config as {item.run.variant}")
            out.append(Outcome(follower, "cached", copy_id))
        return out

    def _failed(self, item: _Item, error: str) -> list[Outcome]:
        run_id = self._ensure_run(item)
        history = "".join(
            f"attempt {i + 1}: {e.splitlines()[0]}\n" for i, e in enumerate(item.errors)
        )
        self.tracker.fail_run(run_id, history + error)
        self.progress.note(item.run, "failed", error.splitlines()[0][:200])
        out = [Outcome(item.run, "failed", run_id, error)]
        for follower in item.group[1:]:
            self.progress.note(follower, "failed", f"same config as {item.run.variant}")
            out.append(Outcome(follower, "failed", None, error))
        return out


def expected_cost(run: RunSpec) -> float:
    """A relative training cost: parameters x epochs x tasks (a proxy, only ever compared)."""
    return float(max(run.params, 1)) * run.train.epochs * len(run.tasks)


def launch_order(todo: list[list[RunSpec]]) -> list[list[RunSpec]]:
    """Costliest runs first (stable otherwise): with runs of unequal length on a few slots,
    longest-first leaves the short runs to fill the gaps at the end instead of a long run
    starting last and running alone (measured: the quickstart's 4 runs on 2 slots)."""
    return sorted(todo, key=lambda group: -expected_cost(group[0]))


def _needs(run: RunSpec) -> tuple[float, float]:
    return float(run.resources.cpus), float(run.resources.gpus)


def _resources(cluster: dict[str, float]) -> tuple[float, float]:
    return float(cluster.get("CPU", 0.0)), float(cluster.get("GPU", 0.0))


def fits(
    need: tuple[float, float], busy: tuple[float, float], capacity: tuple[float, float]
) -> bool:
    """Whether a run needing (CPUs, GPUs) can start now beside what the study already holds.

    The driver hands Ray only runs that can start at once. Submitted early, they would wait in
    Ray's queue, which starts them in its own order when a slot frees, not costliest first
    (measured: the quickstart's longest run started last, behind a short one, and ran alone at
    the end). With nothing held, a run is always handed over, so Ray's own handling of a run
    larger than the cluster (waiting for an autoscaler) is unchanged.
    """
    if busy == (0.0, 0.0):
        return True
    return all(b + n <= c + 1e-9 for n, b, c in zip(need, busy, capacity, strict=True))


def describe(error: BaseException) -> str:
    """A one-line cause first (for tables and tags), then the remote traceback."""
    import ray.exceptions as rex

    if isinstance(error, rex.RayTaskError):
        cause = getattr(error, "cause", None) or error
        if isinstance(cause, rex.RayTaskError) and cause is not error:
            return describe(cause)
        return f"{type(cause).__name__}: {cause}\n{error}"
    if isinstance(error, rex.WorkerCrashedError | rex.NodeDiedError | rex.TaskCancelledError):
        return f"worker died: {type(error).__name__}: {error}"
    return f"{type(error).__name__}: {error}"
