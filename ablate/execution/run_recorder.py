"""What a run's events and endings write: its MLflow child run (through the Tracker) and its
line in the progress display. The Ray side (:mod:`ablate.execution.ray_exec`) decides when a
run starts, retries or stops; this module decides what that means for the record.

The MLflow child run is created when a worker actually starts (a run queued behind busy CPUs
is not shown as RUNNING). Every write is idempotent (:mod:`ablate.tracking.run_log`), so a
run's journal can be replayed at its end to recover events a lost event actor held.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Protocol

from ablate import vocab
from ablate.execution.failures import stored_events
from ablate.execution.outcome import Outcome, slot_of
from ablate.execution.progress import StudyProgress
from ablate.execution.worker import RunResult
from ablate.plan.runs import RunSpec
from ablate.tracking.tracker import CheckpointMissingError, Tracker
from ablate.workdir import Workdir


class RunMonitor(Protocol):
    """Watches evaluations as they stream in and may stop runs early (e.g. Optuna pruning)."""

    def on_eval(self, run: RunSpec, epoch: int, success: float) -> None: ...

    def should_stop(self, run: RunSpec) -> bool: ...


@dataclass
class RunItem:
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


class RunRecorder:
    """Records the runs of one study's invocation; the caller owns the study-level state."""

    def __init__(
        self,
        workdir: Workdir,
        tracker: Tracker,
        exp_id: str,
        parent_id: str,
        existing: dict[tuple, Any],
        progress: StudyProgress,
        monitor: RunMonitor | None = None,
    ) -> None:
        self.workdir, self.tracker, self.progress = workdir, tracker, progress
        self.exp_id, self.parent_id, self.existing = exp_id, parent_id, existing
        self.monitor = monitor

    def ensure_run(self, item: RunItem) -> str:
        """The MLflow child run of ``item`` (created, or re-opened when interrupted before)."""
        if item.mlflow_run_id is None:
            slot = self.existing.get(slot_of(item.run))
            item.mlflow_run_id = self.tracker.start_run(
                self.exp_id, self.parent_id, item.run, slot, item.attempt
            )
        else:
            self.tracker.note_attempt(item.mlflow_run_id, item.attempt)
        return item.mlflow_run_id

    def handle(self, item: RunItem, event: dict[str, Any]) -> None:
        """One event a worker streamed: started, train, recovered or eval."""
        kind = event.get("type")
        if kind == "started":
            run_id = self.ensure_run(item)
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

    def finished(self, item: RunItem, result: RunResult) -> list[Outcome]:
        """FINISHED with its timings and checkpoint; same-key followers get copies."""
        run_id = self.ensure_run(item) if item.mlflow_run_id is None else item.mlflow_run_id
        for event in stored_events(self.workdir.run_location(item.run.run_key)):
            self.handle(item, {**event, "media": None})  # idempotent: only what was lost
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
            return self.failed(item, f"{type(e).__name__}: {e}")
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

    def failed(self, item: RunItem, error: str) -> list[Outcome]:
        """FAILED with every attempt's first line and the last error; followers fail too."""
        run_id = self.ensure_run(item)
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

    def pruned(self, item: RunItem) -> list[Outcome]:
        """KILLED and tagged pruned: the monitor gave up on it (not retried)."""
        run_id = self.ensure_run(item) if item.mlflow_run_id is None else item.mlflow_run_id
        self.tracker.set_tags(run_id, {vocab.TAG_PRUNED: "true"})
        self.tracker.fail_run(run_id, "stopped early (pruned)", status="KILLED")
        self.progress.note(item.run, "pruned")
        return [Outcome(run, "pruned", run_id if run is item.run else None) for run in item.group]

    def killed(self, item: RunItem) -> None:
        """KILLED by a stop of the driver (Ctrl-C, SIGTERM, a driver error): resumes later."""
        if item.mlflow_run_id is not None:
            self.tracker.fail_run(item.mlflow_run_id, "interrupted", status="KILLED")
        self.progress.note(item.run, "killed")
