"""`ablate tune`: an Optuna search over a spec's `search:` space, run by the same scheduler.

Each trial is one variant (``trial-NNN``: the base variant's diff plus the sampled point) of the
tuning study; its runs (task x seed, as the spec says) go through :func:`run_study`, so they are
tracked as MLflow child runs of the study, deduplicated by run key (a trial that samples an
already-trained config reuses the FINISHED run) and resumable from checkpoints.

The Optuna study lives in the work directory's RDB storage (``optuna.db``) under the spec's name,
so re-running the command resumes: trials left RUNNING by a crashed driver are marked FAIL and
their parameters enqueued again, and only the missing number of trials is added. Pruning is fed
by the periodic evaluations (step = epoch); a pruned trial's runs are stopped and tagged.
"""

from __future__ import annotations

import os
import time
from collections import defaultdict
from dataclasses import dataclass
from typing import Any

import optuna
import yaml
from optuna.trial import TrialState

from ablate import vocab
from ablate.execution.progress import StudyProgress
from ablate.execution.scheduler import run_study, study_lock
from ablate.plan.runs import RunSpec, plan
from ablate.report.checkpoints import select_checkpoints
from ablate.spec.models import StudySpec, VariantSpec
from ablate.spec.search import SearchSpec, decode_params, point_to_diff, suggest
from ablate.spec.tuning import tuning_spec
from ablate.tracking.results import load_study_runs, tidy_table
from ablate.tracking.tracker import Tracker
from ablate.workdir import Workdir
from core_policy.variants import deep_merge

TRIAL_ATTR_VARIANT = "ablate_variant"
DONE_STATES = (TrialState.COMPLETE, TrialState.PRUNED)


class TuneError(ValueError):
    """A user-facing problem with a tuning request (printed without a traceback)."""


@dataclass
class TrialSummary:
    number: int
    variant: str
    state: str
    value: float | None
    params: dict[str, Any]


@dataclass
class TuneOutcome:
    trials: list[TrialSummary]
    best: TrialSummary | None
    seconds: float
    added: int  # trials completed or pruned by this invocation


def search_of(spec: StudySpec) -> SearchSpec:
    if spec.search is None:
        raise TuneError(f"spec {spec.name!r} has no `search:` section to tune")
    if spec.search.base_variant not in [v.name for v in spec.variants]:
        names = [v.name for v in spec.variants]
        raise TuneError(
            f"search.base_variant {spec.search.base_variant!r} is not a variant {names}"
        )
    return spec.search


def open_study(spec: StudySpec, workdir: Workdir, create: bool = True) -> optuna.Study:
    search = search_of(spec)
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    if not create:
        return optuna.load_study(study_name=spec.name, storage=workdir.optuna_storage)
    return optuna.create_study(
        study_name=spec.name,
        storage=workdir.optuna_storage,
        load_if_exists=True,
        direction=search.direction,
        sampler=search.make_sampler(),
        pruner=search.make_pruner(),
    )


def trial_name(number: int) -> str:
    return f"trial-{number:03d}"


def trial_variant(spec: StudySpec, number: int, point: dict[str, Any]) -> VariantSpec:
    base = next(v for v in spec.variants if v.name == search_of(spec).base_variant)
    diff = deep_merge(base.diff.model_dump(mode="json"), point_to_diff(point))
    return VariantSpec.model_validate(
        {
            "name": trial_name(number),
            "axis": "search",
            "diff": diff,
            "description": f"optuna trial {number}",
        }
    )


def trial_spec(spec: StudySpec, variants: list[VariantSpec]) -> StudySpec:
    """The tuning study as a plain study whose variants are the trials (first = baseline),
    evaluated on the tuning eval seeds, never on the episodes the study reports on."""
    return tuning_spec(spec, variants)


class _Pruning:
    """Receives every run's evaluations and reports a trial's mean once all its runs have one."""

    def __init__(
        self, trials: dict[str, optuna.Trial], runs_per_trial: dict[str, int], warmup_evals: int
    ) -> None:
        self.trials, self.runs_per_trial = trials, runs_per_trial
        self.warmup_evals = warmup_evals
        self.values: dict[tuple[str, int], list[float]] = defaultdict(list)
        self.reports: dict[str, int] = defaultdict(int)
        self.pruned: set[str] = set()

    def on_eval(self, run: RunSpec, epoch: int, success: float) -> None:
        variant = run.variant
        if variant not in self.trials or variant in self.pruned:
            return
        values = self.values[(variant, epoch)]
        values.append(success)
        if len(values) == self.runs_per_trial[variant]:
            trial = self.trials[variant]
            trial.report(sum(values) / len(values), epoch)
            self.reports[variant] += 1
            if self.reports[variant] > self.warmup_evals and trial.should_prune():
                self.pruned.add(variant)

    def should_stop(self, run: RunSpec) -> bool:
        return run.variant in self.pruned


def objective_value(spec: StudySpec, workdir: Workdir, variant: str) -> float | None:
    """The trial's objective from what MLflow holds (also for runs reused from the cache)."""
    search = search_of(spec)
    records = [r for r in load_study_runs(workdir.tracking_uri, spec.name) if r.variant == variant]
    if search.objective == "metric":
        found = (r.metrics.get(str(search.metric)) for r in records)  # each run's latest value
        vals = [v for v in found if v is not None]
        return sum(vals) / len(vals) if vals else None
    picked = select_checkpoints(tidy_table(records), spec.eval.checkpoint)
    picked = picked[~picked["interim"]]  # an unfinished (pruned, killed) trial has no value
    return None if picked.empty else float(picked["success"].mean())


def _recover(study: optuna.Study, search: SearchSpec) -> int:
    """Trials RUNNING in storage while we hold the lock were left by a dead driver."""
    stale = study.get_trials(deepcopy=False, states=(TrialState.RUNNING,))
    for t in stale:
        study.tell(t.number, state=TrialState.FAIL)
        study.enqueue_trial(decode_params(t.params, search.space), skip_if_exists=False)
    return len(stale)


def tune(
    spec: StudySpec,
    workdir: Workdir,
    *,
    trials: int | None = None,
    address: str | None = None,
    max_parallel: int | None = None,
    progress: StudyProgress | None = None,
) -> TuneOutcome:
    """Run until the study has ``trials`` (default: search.trials) completed or pruned trials."""
    t0 = time.time()
    search = search_of(spec)
    target = trials or search.trials
    if (points := search.grid_points()) is not None:  # a grid tries each point once
        target = min(target, points)
    width = max_parallel or max(1, int((os.cpu_count() or 1) // spec.resources.cpus))
    added = 0
    with study_lock(workdir, f"{spec.name}.tune"):
        study = open_study(spec, workdir)
        if (n := _recover(study, search)) and progress is not None:
            progress.line(
                f"[yellow]{n} trial(s) left running by a stopped driver: retrying[/yellow]"
            )
        while (done := len(study.get_trials(deepcopy=False, states=DONE_STATES))) < target:
            batch = [study.ask() for _ in range(min(width, target - done))]
            told = _run_batch(spec, workdir, study, batch, address, max_parallel, progress)
            if not told:  # every trial failed: asking for more would only fail the same way
                raise TuneError(_all_failed(spec, workdir, batch))
            added += told
    summaries = summarize(spec, workdir)
    best = _best(summaries, search)
    return TuneOutcome(summaries, best, time.time() - t0, added)


def _run_batch(
    spec: StudySpec,
    workdir: Workdir,
    study: optuna.Study,
    batch: list[optuna.Trial],
    address: str | None,
    max_parallel: int | None,
    progress: StudyProgress | None,
) -> int:
    search = search_of(spec)
    variants: dict[str, tuple[optuna.Trial, VariantSpec]] = {}
    for trial in batch:
        v = trial_variant(spec, trial.number, suggest(trial, search.space))
        trial.set_user_attr(TRIAL_ATTR_VARIANT, v.name)
        variants[v.name] = (trial, v)
    known = [_variant_of(spec, t) for t in study.get_trials(deepcopy=False) if _variant_of(spec, t)]
    everything = [v for v in known if v is not None and v.name not in variants]
    tspec = trial_spec(spec, [*everything, *(v for _, v in variants.values())])
    runs = [r for r in plan(tspec) if r.variant in variants]
    counts = defaultdict(int)
    for r in runs:
        counts[r.variant] += 1
    trials = {name: t for name, (t, _) in variants.items()}
    monitor = _Pruning(trials, dict(counts), search.pruner.warmup_evals)
    if progress is None:
        progress = StudyProgress(len(runs), enabled=False)
    else:
        progress.add_total(len(runs))
    outcome = run_study(
        tspec,
        runs,
        workdir,
        address=address,
        max_parallel=max_parallel,
        progress=progress,
        monitor=monitor,
    )
    by_variant: dict[str, list[Any]] = defaultdict(list)
    for o in outcome.outcomes:
        by_variant[o.run.variant].append(o)
    tracker = Tracker(workdir)
    told = 0
    for name, (trial, _v) in variants.items():
        for o in by_variant[name]:
            if o.mlflow_run_id:
                tracker.set_tags(o.mlflow_run_id, {vocab.TAG_TRIAL: str(trial.number)})
        statuses = {o.status for o in by_variant[name]}
        if name in monitor.pruned:
            study.tell(trial, state=TrialState.PRUNED)
            told += 1
        elif statuses <= {"finished", "cached"}:
            value = objective_value(spec, workdir, name)
            study.tell(trial, value, state=None if value is not None else TrialState.FAIL)
            told += value is not None
        else:
            study.tell(trial, state=TrialState.FAIL)
    return told


def _all_failed(spec: StudySpec, workdir: Workdir, batch: list[optuna.Trial]) -> str:
    """The message of a batch whose every trial failed: which trials, and the first error."""
    names = [trial_name(t.number) for t in batch]
    runs = load_study_runs(workdir.tracking_uri, spec.name)
    errors = [
        r.tags.get(vocab.TAG_ERROR, "") for r in runs if r.status == "FAILED" and r.variant in names
    ]
    first = next((e.strip().splitlines()[-1] for e in errors if e.strip()), "no error recorded")
    return (
        f"every trial of the last batch failed ({', '.join(names)}): {first}; fix the cause "
        f"and run `ablate tune` again (finished trials are kept)"
    )


def _variant_of(spec: StudySpec, t: optuna.trial.FrozenTrial) -> VariantSpec | None:
    """Rebuild an earlier trial's variant (so the parent run lists every trial)."""
    if TRIAL_ATTR_VARIANT not in t.user_attrs or t.state not in DONE_STATES:
        return None
    point = decode_params(t.params, search_of(spec).space)
    return trial_variant(spec, t.number, point)


def summarize(spec: StudySpec, workdir: Workdir) -> list[TrialSummary]:
    search = search_of(spec)
    study = open_study(spec, workdir, create=False)
    return [
        TrialSummary(
            t.number,
            t.user_attrs.get(TRIAL_ATTR_VARIANT, f"trial-{t.number:03d}"),
            t.state.name,
            t.value,
            decode_params(t.params, search.space),
        )
        for t in study.get_trials(deepcopy=False)
    ]


def _best(summaries: list[TrialSummary], search: SearchSpec) -> TrialSummary | None:
    done = [s for s in summaries if s.state == "COMPLETE" and s.value is not None]
    if not done:
        return None
    sign = 1 if search.direction == "maximize" else -1
    return max(done, key=lambda s: (sign * float(s.value or 0.0), -s.number))


def best_variant_yaml(spec: StudySpec, workdir: Workdir) -> str:
    """The best trial as a variant diff ready to paste under `variants:` of a spec."""
    try:
        summaries = summarize(spec, workdir)
    except KeyError:
        raise TuneError(
            f"no tuning study {spec.name!r} in {workdir.root}; run `ablate tune` first"
        ) from None
    best = _best(summaries, search_of(spec))
    if best is None:
        raise TuneError(f"tuning study {spec.name!r} has no completed trial yet")
    v = trial_variant(spec, best.number, best.params)
    diff = {k: val for k, val in v.diff.model_dump(mode="json").items() if val}
    entry = {"name": f"tuned-{best.number:03d}", "axis": "tuned", "diff": diff}
    header = f"# best of {len(summaries)} trials: trial {best.number}, objective {best.value:.4f}\n"
    return header + yaml.safe_dump([entry], sort_keys=False, default_flow_style=None)
