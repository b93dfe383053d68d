"""Executing a plan: skip what is finished, dedupe by run key, resume what was interrupted.

The driver is the single writer of MLflow state. For every planned run it decides:
- FINISHED in this study under the same key: skip ("cached");
- FINISHED anywhere else in the work directory (another study, or a same-config variant):
  copy its results into a child run of this study, tagged with the source ("cached");
- otherwise train it on Ray (:mod:`ablate.execution.ray_exec`); runs sharing a key train once.
A task that raises, hits a NaN loss or whose worker dies becomes a FAILED run (after
``retries`` relaunches, each resuming from the last checkpoint) while the others continue.

A study lock makes "RUNNING in MLflow but no driver holds the lock" mean "stale": the next
invocation marks such runs KILLED, then resumes them from their checkpoints. It has two halves
(:mod:`ablate.workdir`): a file lock in the work directory, and a lease in the tracking store
(:mod:`ablate.tracking.study_lease`) that refuses a driver on another machine or in another
work directory against the same store, naming the holder.

The MLflow store belongs to the driver. What workers share is the
storage (``--storage``, :mod:`ablate.storage`): each run's checkpoint and journal, and the
run's exclusive lease beside them (:mod:`ablate.execution.lease`: a file lock on a path, a
conditional-write lease object on S3), so two drivers of studies that share a run key, or a
retry racing a lost attempt, never train the same run state at once.
"""

from __future__ import annotations

import time
from contextlib import ExitStack
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

from ablate import vocab
from ablate.execution.outcome import Outcome, slot_of
from ablate.execution.progress import StudyProgress
from ablate.plan.runs import RunSpec
from ablate.spec.models import StudySpec
from ablate.storage import probe_conditional_writes
from ablate.tracking.snapshot import completed_study
from ablate.workdir import StudyBusyError, Workdir, study_lock, study_locked

__all__ = ["StudyBusyError", "plan_rows", "run_study", "study_lock", "study_locked"]

if TYPE_CHECKING:
    from ablate.execution.run_recorder import RunMonitor


PLAN_COLUMNS = ("variant", "axis", "task", "seed", "params", "run_key", "status")


def plan_rows(spec: StudySpec, runs: list[RunSpec], workdir: Workdir) -> list[dict[str, Any]]:
    """The plan table: one row per run with its current status (never creates a store)."""
    if workdir.store_exists:
        from ablate.tracking.tracker import Tracker  # MLflow: only when there is a store

        statuses = Tracker(workdir).statuses(spec.name, runs, study_locked(workdir, spec.name))
    else:
        statuses = ["pending"] * len(runs)
    return [
        {
            "variant": r.variant,
            "axis": r.axis,
            "task": r.task,
            "seed": r.seed,
            "params": r.params,
            "run_key": r.run_key,
            "status": s,
        }
        for r, s in zip(runs, statuses, strict=True)
    ]


@dataclass
class StudyOutcome:
    outcomes: list[Outcome] = field(default_factory=list)
    seconds: float = 0.0

    def count(self, status: str) -> int:
        return sum(o.status == status for o in self.outcomes)

    @property
    def ok(self) -> bool:
        return all(o.status in ("finished", "cached", "pruned") for o in self.outcomes)


def run_study(
    spec: StudySpec,
    runs: list[RunSpec],
    workdir: Workdir,
    *,
    address: str | None = None,
    max_parallel: int | None = None,
    retries: int = 0,
    progress: StudyProgress | None = None,
    monitor: RunMonitor | None = None,
) -> StudyOutcome:
    """Bring every run of the plan to FINISHED (or FAILED), tracking everything in MLflow.

    A study the store already shows complete returns at once, without importing MLflow or Ray
    (ablate.tracking.snapshot: it only skips what the full path would skip too).
    """
    t0 = time.time()
    progress = progress or StudyProgress(len(runs), enabled=False)
    with study_lock(workdir, spec.name), ExitStack() as held:
        done = completed_study(
            workdir.tracking_uri, spec.name, [slot_of(r) for r in runs], vocab.spec_digest(spec)
        )
        if done is not None:
            for run in runs:
                progress.note(run, "cached")
            outcomes = [Outcome(run, "cached", done[slot_of(run)]) for run in runs]
            return StudyOutcome(outcomes, time.time() - t0)
        from ablate.execution.ray_exec import RayExecutor  # Ray and MLflow: only with work to do
        from ablate.execution.run_recorder import RunRecorder
        from ablate.tracking.tracker import Tracker

        tracker = Tracker(workdir)
        held.enter_context(tracker.hold(spec.name))  # refuses a second driver, naming the first
        exp_id = tracker.experiment_id(spec.name, create=True)
        assert exp_id is not None
        for name in tracker.mark_stale(exp_id):
            progress.line(f"[yellow]marked KILLED[/yellow] {name} (its driver had stopped)")
        exp_id, parent_id = tracker.begin_study(spec)
        existing = tracker.study_runs(exp_id)
        finished = tracker.finished_by_key()
        outcome = StudyOutcome()
        todo: dict[str, list[RunSpec]] = {}  # run_key -> [leader, followers...]
        for run in runs:
            slot = existing.get(slot_of(run))
            if slot is not None and slot.info.status == "FINISHED":
                outcome.outcomes.append(Outcome(run, "cached", slot.info.run_id))
                progress.note(run, "cached")
            elif run.run_key in finished:
                src = finished[run.run_key]
                run_id = tracker.copy_run(exp_id, parent_id, run, src, slot)
                outcome.outcomes.append(Outcome(run, "cached", run_id))
                progress.note(run, "cached", f"from study {src.data.tags.get(vocab.TAG_STUDY)}")
            else:
                todo.setdefault(run.run_key, []).append(run)
        status = "FINISHED"
        try:
            if todo:
                probe_conditional_writes(workdir.storage)  # S3: If-Match honoured?
                recorder = RunRecorder(
                    workdir, tracker, exp_id, parent_id, existing, progress, monitor
                )
                pool = RayExecutor(workdir, recorder, address)
                outcome.outcomes += pool.execute(list(todo.values()), max_parallel, retries)
            if not outcome.ok:
                status = "FAILED"
        except BaseException:
            status = "KILLED"
            raise
        finally:
            outcome.seconds = time.time() - t0
            tracker.end_study(parent_id, status, outcome.seconds)
    return outcome
