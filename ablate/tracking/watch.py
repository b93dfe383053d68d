"""What ``ablate status`` shows, read from the store alone: from any shell, on any machine.

The driver's live display exists only in the driver's terminal; this view rebuilds it from what
the driver wrote into the tracking store, so a study can be followed from another terminal (or
after the driver's terminal is gone). Per run: its state, epoch of its total, last loss, last
mean success, elapsed time and an estimate of the time left; for the study, who holds it
(:mod:`ablate.tracking.study_lease`) and an estimated finish. Nothing here writes.

Estimates: a run's seconds per epoch come from the timestamps of its last few ``loss`` points
(evaluations between them included); a run not started yet takes the mean of the others'; the
study's finish lays the remaining runs over as many slots as runs are running now
(:func:`ablate.design.cost.makespan`). No driver holding the study: no finish to estimate.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from datetime import UTC, datetime
from typing import Any

from mlflow.entities import Run
from mlflow.tracking import MlflowClient
from rich.table import Table

from ablate import vocab
from ablate.design.cost import makespan
from ablate.plan.runs import RunSpec
from ablate.tracking import store
from ablate.tracking.study_lease import Holder, is_claim, study_holder
from ablate.tracking.tracker import Tracker
from ablate.workdir import Workdir, study_locked

TERMINAL = ("finished", "cached", "failed")
_STYLE = {"finished": "green", "cached": "cyan", "running": "blue", "failed": "red",
          "killed": "yellow", "pending": "dim"}  # fmt: skip
_RATE_POINTS = 6  # loss points a run's seconds per epoch are measured over


@dataclass
class RunView:
    """One run's line of the view (JSON keys as the field names)."""

    variant: str
    axis: str
    task: str
    seed: int
    params: int | None
    run_key: str
    status: str  # finished | cached | running | killed | failed | pending (as `ablate plan`)
    epoch: int | None = None
    epochs: int | None = None
    loss: float | None = None
    success: float | None = None
    elapsed_s: float | None = None
    eta_s: float | None = None
    s_per_epoch: float | None = field(default=None, repr=False)


@dataclass
class StudyView:
    """The study at one moment: its runs, who drives it, and when it should be done."""

    study: str
    state: str  # running (a driver holds it) | done (every run finished or failed) | idle
    runs: list[RunView]
    holder: Holder | None = None
    eta_s: float | None = None
    at: float = field(default_factory=time.time)

    @property
    def done(self) -> bool:
        return self.state == "done"

    def counts(self) -> dict[str, int]:
        out: dict[str, int] = {}
        for run in self.runs:
            out[run.status] = out.get(run.status, 0) + 1
        return out

    def to_json(self) -> dict[str, Any]:
        finish = None if self.eta_s is None else _iso(self.at + self.eta_s)
        holder = None
        if self.holder is not None:
            holder = asdict(self.holder) | {"live": self.holder.live(self.at)}
        runs = [{k: v for k, v in asdict(r).items() if k != "s_per_epoch"} for r in self.runs]
        return {
            "study": self.study,
            "state": self.state,
            "at": _iso(self.at),
            "counts": self.counts(),
            "eta_s": _round(self.eta_s),
            "estimated_finish": finish,
            "holder": holder,
            "runs": runs,
        }


def study_view(workdir: Workdir, study: str, planned: Sequence[RunSpec]) -> StudyView:
    """The view of ``study``'s planned runs (the plan of its spec, or of its recorded spec)."""
    now = time.time()
    if not workdir.store_exists:  # nothing ran here yet; reading must not create a store
        pending = [
            _row(
                None,
                r.variant,
                r.axis,
                r.task,
                r.seed,
                r.params,
                r.run_key,
                "pending",
                r.train.epochs,
                None,
                now,
            )
            for r in planned
        ]
        return StudyView(study, "idle" if pending else "done", pending, at=now)
    tracker = Tracker(workdir)
    client = tracker.client
    holder = study_holder(client, study)
    held = (holder is not None and holder.live(now)) or study_locked(workdir, study)
    exp_id = tracker.experiment_id(study)
    stored = tracker.study_runs(exp_id) if exp_id else {}
    states = tracker.statuses(study, list(planned), held)
    rows = []
    for spec, state in zip(planned, states, strict=True):
        run = stored.get((spec.variant, spec.task, spec.seed, spec.run_key))
        rows.append(
            _row(
                client,
                spec.variant,
                spec.axis,
                spec.task,
                spec.seed,
                spec.params,
                spec.run_key,
                state,
                spec.train.epochs,
                run,
                now,
            )
        )
    finished = all(r.status in TERMINAL for r in rows)
    state = "running" if held else "done" if finished else "idle"
    return StudyView(study, state, rows, holder, _study_eta(rows) if held else None, now)


def study_summaries(workdir: Workdir) -> list[dict[str, Any]]:
    """One row per study in the store: run counts by state (running only while driven)."""
    client = MlflowClient(workdir.tracking_uri)
    rows = []
    for exp in client.search_experiments():
        if is_claim(exp.name):
            continue
        found = store.search_runs(client, [exp.experiment_id], f"tags.`{vocab.TAG_KIND}` LIKE '%'")
        if not any(r.data.tags.get(vocab.TAG_KIND) == vocab.KIND_STUDY for r in found):
            continue
        holder = study_holder(client, exp.name)
        held = (holder is not None and holder.live()) or study_locked(workdir, exp.name)
        counts = dict.fromkeys(("finished", "running", "failed", "killed"), 0)
        kinds = [r for r in found if r.data.tags.get(vocab.TAG_KIND) == vocab.KIND_RUN]
        for run in kinds:
            counts[_state(run, held)] = counts.get(_state(run, held), 0) + 1
        rows.append({"study": exp.name, "runs": len(kinds), **counts})
    return rows


def render(view: StudyView) -> Table:
    """The view as one rich table: title with the counts, a line per run, the finish below."""
    counts = ", ".join(f"{n} {state}" for state, n in view.counts().items())
    table = Table(title=f"study {view.study}: {counts or 'no runs'}", caption_justify="left")
    for col in ("run", "state", "epoch", "loss", "success", "elapsed", "left"):
        table.add_column(col, justify="left" if col in ("run", "state") else "right")
    for r in view.runs:
        style = _STYLE.get(r.status, "white")
        table.add_row(
            f"{r.variant} {r.task} s{r.seed} [dim]{r.run_key[:8]}[/dim]",
            f"[{style}]{r.status}[/{style}]",
            f"{'-' if r.epoch is None else r.epoch}/{'?' if r.epochs is None else r.epochs}",
            "-" if r.loss is None else f"{r.loss:.4f}",
            "-" if r.success is None else f"{r.success:.2f}",
            clock(r.elapsed_s),
            clock(r.eta_s) if r.status == "running" else "",
        )
    table.caption = caption(view)
    return table


def caption(view: StudyView) -> str:
    """Who drives the study and when it should be done (or why nothing moves)."""
    if view.state == "done":
        return "done"
    who = ""
    if view.holder is not None and view.holder.live(view.at):
        who = f"driven by {view.holder.describe()}; "
    if view.state == "idle":
        return "no driver is running this study: `ablate run` resumes it"
    if view.eta_s is None:
        return who + "estimated finish: unknown (no epoch timed yet)"
    finish = datetime.fromtimestamp(view.at + view.eta_s, UTC).strftime("%H:%M:%S UTC")
    return who + f"estimated finish {finish} (in {clock(view.eta_s)})"


def clock(seconds: float | None) -> str:
    """12s, 3m05s, 2h07m: short enough for a table cell."""
    if seconds is None:
        return "-"
    s = round(seconds)
    if s < 60:
        return f"{s}s"
    if s < 3600:
        return f"{s // 60}m{s % 60:02d}s"
    return f"{s // 3600}h{s % 3600 // 60:02d}m"


# ---------------------------------------------------------------------- one run
def _row(
    client: MlflowClient | None,
    variant: str,
    axis: str,
    task: str,
    seed: int,
    params: int | None,
    key: str,
    state: str,
    epochs: int | None,
    run: Run | None,
    now: float,
) -> RunView:
    row = RunView(variant, axis, task, seed, params, key, state, epochs=epochs)
    if run is None or client is None:
        return row
    metrics = run.data.metrics
    row.success = metrics.get(vocab.METRIC_SUCCESS)
    row.loss = metrics.get("loss")
    start = (run.info.start_time or 0) / 1000
    end = (run.info.end_time or 0) / 1000 if state != "running" else None
    if state in ("finished", "cached"):
        row.epoch = epochs
        run_s = metrics.get(vocab.METRIC_RUN_SECONDS)
        row.elapsed_s = run_s if run_s else (end - start if end and start else None)
        row.eta_s = 0.0
        if row.elapsed_s and epochs:
            row.s_per_epoch = row.elapsed_s / epochs
        return row
    history = sorted(
        client.get_metric_history(run.info.run_id, "loss") if "loss" in metrics else [],
        key=lambda m: m.step,
    )
    if history:
        row.epoch, row.loss = int(history[-1].step), history[-1].value
    if start:
        row.elapsed_s = max(0.0, (end or now) - start)
    tail = history[-_RATE_POINTS:]
    if len(tail) >= 2 and tail[-1].step > tail[0].step:
        row.s_per_epoch = (
            (tail[-1].timestamp - tail[0].timestamp) / 1000 / (tail[-1].step - tail[0].step)
        )
    elif row.epoch and row.elapsed_s:
        row.s_per_epoch = row.elapsed_s / row.epoch
    if state == "running" and row.s_per_epoch is not None and epochs is not None:
        since_last = now - history[-1].timestamp / 1000 if history else 0.0
        left = row.s_per_epoch * (epochs - (row.epoch or 0)) - since_last
        row.eta_s = max(0.0, left)
    return row


def _state(run: Run, held: bool) -> str:
    status = {"FINISHED": "finished", "FAILED": "failed", "KILLED": "killed"}
    if run.info.status == "RUNNING":
        return "running" if held else "killed"
    return status.get(run.info.status, "pending")


def _study_eta(rows: list[RunView]) -> float | None:
    """Seconds until every unfinished run is done, on as many slots as run now."""
    rates = [r.s_per_epoch for r in rows if r.s_per_epoch]
    mean_rate = sum(rates) / len(rates) if rates else None
    running = [r for r in rows if r.status == "running"]
    durations = []
    for row in rows:
        if row.status in TERMINAL:
            continue
        if row.status == "running":
            if row.eta_s is None:
                return None
            durations.append(row.eta_s)
            continue
        rate = row.s_per_epoch or mean_rate
        if rate is None or row.epochs is None:
            return None
        durations.append(rate * (row.epochs - (row.epoch or 0)))
    if not durations:
        return 0.0
    return makespan(durations, max(1, len(running)))


def _iso(t: float) -> str:
    return datetime.fromtimestamp(t, UTC).isoformat(timespec="seconds")


def _round(x: float | None) -> float | None:
    return None if x is None else round(x, 1)
