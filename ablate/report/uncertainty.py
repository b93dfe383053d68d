"""Intervals that carry every random level of an ablation design: seeds, states, episodes.

A study's number for a variant rests on three random draws: which training seeds it got (a
run's true success varies from seed to seed), which initial states the evaluation met (the
estimand is success over the task's initial-state distribution, and every run of every variant
met the *same* sample of it), and each run's luck on those states. The method, a
*hierarchical posterior simulation*, draws ``reps`` replicates of the whole design:

1. **States and episodes** (:mod:`ablate.report.run_draws`). Per task, one Bayesian-bootstrap
   weight vector over its evaluation states (with one unseen prior state, Jeffreys), shared by
   every run, evaluation and variant; a run's rate is the weighted mean of its outcomes. The
   mean over seeds keeps the states' sampling error, a difference stays paired and gains the
   variant x state term. Runs without per-episode records fall back to Jeffreys draws.
2. **Checkpoint rule.** The rule is re-applied to the drawn rates inside every replicate; a
   selecting rule (``best_k_mean:K``) re-selects on evaluations correlated through the shared
   states, and its winner's-curse optimism is removed from the centre (bootstrap bias
   correction), not kept in it.
3. **Seeds** (:mod:`ablate.report.seed_variance`). The mean over a cell's S seeds is shifted by
   N(0, sigma^2 / S); sigma^2 is estimated from the study (two-way seeds x states analysis: the
   runs' own luck is subtracted, the spread of state difficulty is not) with its uncertainty
   propagated. Mixed training: one policy per seed serves every task, so the shift has a part
   shared by the variant's tasks, sized by the variance of a policy's mean over its tasks, and
   degrees of freedom count policies. One seed per cell: a stated prior, said in the caption.
4. **Tasks.** Fixed by default (claims are about these tasks); ``resample_tasks`` also
   resamples tasks within their categories.

Every statistic (mean, IQM, P(improvement), paired difference, per task or overall) is computed
on each replicate; intervals are percentile intervals over the replicates, widened where needed
to contain the printed estimate. Coverage is checked against worlds that are not this model
(shared state difficulty and variant x state interaction on the logit scale, seed effects on
the logit scale, cells near 0 and 1, mixed training, best-of-K): bench/interval_coverage.py.
"""

from __future__ import annotations

import hashlib
from collections.abc import Mapping, Sequence
from functools import cached_property

import numpy as np
from scipy.stats import trim_mean

from ablate.report.run_draws import (
    Evaluation,
    Evidence,
    RunEvidence,
    run_draws,
    single_run_interval,
    state_weights,
    task_states,
)
from ablate.report.seed_noise import SeedNoise
from ablate.report.seed_variance import SeedVariance, estimate_seed_variance
from ablate.report.stats import Interval, iqm, mean_score, poi_per_task
from ablate.report.verdicts import DeltaResult, TaskDelta, holm, p_value, verdict
from ablate.rules import DEFAULT_SEED_SD

__all__ = [
    "DEFAULT_SEED_SD",
    "DeltaResult",
    "Evaluation",
    "Evidence",
    "RunEvidence",
    "SeedVariance",
    "estimate_seed_variance",
    "holm",
    "single_run_interval",
]

METHOD = (
    "hierarchical posterior simulation: evaluation states resampled (Bayesian bootstrap, "
    "shared by every run and variant), seed variance, rule re-applied"
)


class Posterior:
    """Replicates of a study's evidence; every statistic of the report is read off them."""

    def __init__(
        self,
        evidence: Evidence,
        tasks: Sequence[str],
        best_k: int | None,
        seed_variance: SeedVariance,
        categories: Mapping[str, str] | None = None,
        resample_tasks: bool = False,
        reps: int = 2000,
        seed: int = 0,
        confidence: float = 0.95,
    ) -> None:
        self.evidence, self.tasks, self.best_k = evidence, list(tasks), best_k
        self.seed_variance, self.reps, self.seed = seed_variance, reps, seed
        self.confidence, self.resample_tasks = confidence, resample_tasks
        cats = categories or {}
        strata: dict[str, list[int]] = {}
        for i, t in enumerate(self.tasks):
            strata.setdefault(cats.get(t, ""), []).append(i)
        self._strata = list(strata.values())
        self._cell_cache: dict[str, list[np.ndarray | None]] = {}
        self._noise = SeedNoise(seed_variance, self.reps, len(self.tasks), self._rng)

    @cached_property
    def method(self) -> str:
        tasks = "tasks resampled within categories" if self.resample_tasks else "tasks fixed"
        return f"{METHOD}; {tasks}; {self.seed_variance.describe()}"

    @cached_property
    def unpaired(self) -> set[str]:
        """Labels with a measured run that has no per-episode records (not state-paired)."""
        return {
            label
            for label, by_task in self.evidence.items()
            for runs in by_task.values()
            for r in runs
            if r.fixed is None and not r.has_outcomes
        }

    # ------------------------------------------------------------------ replicate machinery
    def _rng(self, *names: str) -> np.random.Generator:
        """A generator per quantity, so adding a variant never changes another's interval."""
        digest = hashlib.sha256("\0".join(names).encode()).digest()
        return np.random.default_rng([self.seed, int.from_bytes(digest[:8], "little")])

    @cached_property
    def _task_index(self) -> np.ndarray:
        """(reps, M) task indices per replicate (identity unless tasks are resampled)."""
        rng = self._rng("tasks")
        if not self.resample_tasks:
            return np.tile(np.arange(len(self.tasks)), (self.reps, 1))
        parts = [np.asarray(s)[rng.integers(0, len(s), (self.reps, len(s)))] for s in self._strata]
        return np.concatenate(parts, axis=1)

    @cached_property
    def _states(self) -> dict[str, tuple[list, np.ndarray]]:
        """task -> (its evaluation states, (reps, n + 1) weights shared by every run)."""
        out = {}
        for task in self.tasks:
            runs = [r for by_task in self.evidence.values() for r in by_task.get(task, ())]
            states = task_states(runs)
            out[task] = (states, state_weights(len(states), self.reps, self._rng("states", task)))
        return out

    def _cells(self, label: str) -> list[np.ndarray | None]:
        """Per task, the label's (reps, S) replicate scores, or None where it has no run.

        Drawn on first use per label (each label has generators of its own, so the order
        does not matter): a statistic of two variants does not pay for the study's others.
        """
        if label not in self._cell_cache:
            self._cell_cache[label] = [
                self._cell(label, task, list(self.evidence.get(label, {}).get(task, ())))
                for task in self.tasks
            ]
        return self._cell_cache[label]

    def _cell(self, label: str, task: str, runs: list[RunEvidence]) -> np.ndarray | None:
        if not runs:
            return None
        states, weights = self._states[task]
        draws = np.stack(
            [
                run_draws(
                    r, self.best_k, weights, states, self._rng("run", label, task, str(r.seed))
                )
                for r in runs
            ],
            axis=1,
        )
        if any(r.fixed is None for r in runs):
            # Not clipped to [0, 1]: clipping a replicate truncates the seed noise of
            # cells near 0 or 1 and under-covers; interval ends are clamped instead.
            draws = draws + self._noise.shift(label, task, [r.seed for r in runs])[:, None]
        return draws

    def _interval(
        self, point: float, values: np.ndarray, bounds: tuple[float, float] = (-1.0, 1.0)
    ) -> Interval:
        """Percentile interval of the replicates, clamped to the statistic's range and widened
        to contain the printed estimate (a rate at 0 or 1, or a selection-corrected centre,
        can sit just outside it)."""
        if not np.isfinite(point) or values.size == 0:
            return Interval(float("nan"), float("nan"), float("nan"), self.method)
        tail = (1 - self.confidence) / 2 * 100
        low, high = np.clip(np.percentile(values, [tail, 100 - tail]), *bounds)
        return Interval(point, float(min(low, point)), float(max(high, point)), self.method)

    def _gather(self, cells: list[np.ndarray | None], present: list[int], stat) -> np.ndarray:
        """(reps,) statistic over the present tasks, honouring task resampling."""
        if not self.resample_tasks:
            return stat([cells[t] for t in present])
        keep = set(present)
        out = np.empty(self.reps)
        for r, row in enumerate(self._task_index):
            chosen = [t for t in row if t in keep] or present
            out[r] = stat([cells[t][r : r + 1] for t in chosen])[0]
        return out

    # ------------------------------------------------------------------ statistics
    def present(self, label: str) -> list[int]:
        return [i for i, c in enumerate(self._cells(label)) if c is not None]

    def mean(self, label: str) -> Interval:
        """Unweighted mean over tasks of the per-task mean over runs."""
        return self._aggregate(label, mean_score, _mean_of_cells)

    def iqm(self, label: str) -> Interval:
        """Interquartile mean over all (run, task) scores."""
        return self._aggregate(label, iqm, _iqm_of_cells)

    def _aggregate(self, label: str, point_of, replicate_of) -> Interval:
        """The observed statistic (rliable's) with the interval of its replicates."""
        present = self.present(label)
        if not present:
            return self._interval(float("nan"), np.array([]))
        point = point_of(self._points(label, present))
        values = self._gather(self._cells(label), present, replicate_of)
        return self._interval(point, values, RATE)

    def task(self, label: str, task: str) -> Interval:
        """The task's mean over seeds with states, episodes and seeds as sources."""
        i = self.tasks.index(task)
        cell = self._cells(label)[i]
        if cell is None:
            return self._interval(float("nan"), np.array([]))
        return self._interval(self._cell_point(self.evidence[label][task]), cell.mean(1), RATE)

    def _points(self, label: str, present: Sequence[int]) -> list[np.ndarray]:
        """Per present task, the observed scores of the label's runs (rule applied)."""
        runs = self.evidence[label]
        return [np.array([r.point(self.best_k) for r in runs[self.tasks[i]]]) for i in present]

    def _cell_point(self, runs: Sequence[RunEvidence]) -> float:
        return float(np.mean([r.point(self.best_k) for r in runs]))

    def _shared_tasks(self, x: str, y: str) -> list[int]:
        px, py = set(self.present(x)), set(self.present(y))
        return sorted(px & py)

    def paired(self, x: str, y: str) -> bool:
        """True when both labels' runs are tied to the shared states (episode records)."""
        return x not in self.unpaired and y not in self.unpaired

    def delta(self, x: str, y: str) -> DeltaResult | None:
        """Paired X - Y on the tasks both have; per-task verdicts Holm-adjusted over tasks."""
        present = self._shared_tasks(x, y)
        if not present:
            return None
        cx, cy = self._cells(x), self._cells(y)
        diff: list[np.ndarray | None] = [None] * len(self.tasks)
        for i in present:
            diff[i] = (cx[i].mean(axis=1) - cy[i].mean(axis=1))[:, None]
        points = {
            i: self._cell_point(self.evidence[x][self.tasks[i]])
            - self._cell_point(self.evidence[y][self.tasks[i]])
            for i in present
        }
        draws = self._gather(diff, present, _mean_of_cells)
        overall = self._interval(float(np.mean(list(points.values()))), draws)
        per_task = []
        for i in present:
            d = diff[i][:, 0]
            ci = self._interval(points[i], d)
            per_task.append(TaskDelta(self.tasks[i], points[i], ci.low, ci.high, p_value(d)))
        for t, adjusted in zip(per_task, holm([t.p_value for t in per_task]), strict=True):
            if adjusted < 1 - self.confidence:
                t.verdict = "better" if t.point > 0 else "worse"
        return DeltaResult(
            overall,
            verdict(overall.low, overall.high),
            per_task,
            p_value=p_value(draws),
            paired=self.paired(x, y),
        )

    def probability_of_improvement(self, x: str, y: str, point: float) -> Interval:
        """P(X > Y) over runs, averaged over the shared tasks (ties count half)."""
        present = self._shared_tasks(x, y)
        if not present:
            return self._interval(float("nan"), np.array([]))
        poi: list[np.ndarray | None] = [None] * len(self.tasks)
        for i in present:
            poi[i] = poi_per_task(self._cells(x)[i], self._cells(y)[i])[:, None]
        return self._interval(point, self._gather(poi, present, _mean_of_cells), RATE)


RATE = (0.0, 1.0)  # the range of a success rate (and of a probability)


def _mean_of_cells(cells: list[np.ndarray]) -> np.ndarray:
    """(reps,) unweighted mean over tasks of the per-task mean over runs."""
    return np.mean(np.stack([c.mean(axis=1) for c in cells], axis=1), axis=1)


def _iqm_of_cells(cells: list[np.ndarray]) -> np.ndarray:
    return trim_mean(np.concatenate(cells, axis=1), 0.25, axis=1)
