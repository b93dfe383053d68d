"""Intervals that carry every random level of an ablation design: seeds and episodes.

A study's number for a variant rests on two random draws: which training seeds it got (a run's
true success rate varies from seed to seed) and which evaluation episodes each run met (a
5-episode success rate is uncertain by tens of points). The method, a *hierarchical posterior
simulation*, draws ``reps`` replicates of the whole design:

1. **Episodes.** Every evaluation of every run gets a draw of its true success rate from its
   Jeffreys posterior, Beta(k + 1/2, n - k + 1/2). Unlike resampling the outcomes, this widens
   an all-success or all-failure cell (5/5 is not certainty). When two runs of a comparison met
   the very same episodes (same initial states and diffusion noise, the design of every ablate
   study), their outcomes are drawn *jointly* from a Dirichlet(1/4, 1/4, 1/4, 1/4) posterior over
   the 2x2 table of (both succeed, only X, only Y, neither), whose margins are again Jeffreys:
   episodes that are easy or hard for both variants then cancel in the difference (pairing).
2. **Checkpoint rule.** The rule is re-applied to the drawn rates inside every replicate, so the
   optimism of a selecting rule (``best_k_mean:K``: mean of the K best evaluations) is part of
   the interval, not hidden under it.
3. **Seeds.** The mean over a cell's S training seeds is shifted by N(0, sigma^2 / S) (with mixed
   training, one policy per seed serves every task, so the shift is shared by a variant's tasks,
   not averaged away over them, as in ``ablate plan --design``). sigma^2,
   the seed-to-seed variance of a run's true success, is estimated from the study itself: the
   within-cell variance of the runs' rates pooled over every cell with >= 2 seeds, less the part
   the episodes explain. Its own uncertainty is propagated (a scaled inverse chi-square draw per
   replicate). With one seed per cell it cannot be observed; a stated prior value is used
   instead (``DEFAULT_SEED_SD``, or one measured in an earlier study) and every caption says so.
4. **Tasks.** The task set is fixed by default (rliable's convention: claims are about these
   tasks). ``resample_tasks`` also resamples tasks within their categories, for claims about the
   distribution the tasks were drawn from.

Every statistic (mean, IQM, P(improvement), paired difference, per task or overall) is computed
on each replicate; intervals are percentile intervals over the replicates. Coverage of the mean
and of the paired difference is checked by simulation in the tests.
"""

from __future__ import annotations

import hashlib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np
from scipy.stats import trim_mean

from ablate.report.priors import DEFAULT_SEED_SD
from ablate.report.run_draws import (
    Evaluation,
    Evidence,
    RunEvidence,
    run_draws,
    single_run_interval,
)
from ablate.report.stats import Interval, iqm, mean_score, poi_per_task

__all__ = ["DEFAULT_SEED_SD", "Evaluation", "Evidence", "RunEvidence", "single_run_interval"]

METHOD = "hierarchical posterior simulation (Jeffreys episodes, seed variance, rule re-applied)"


@dataclass(frozen=True)
class SeedVariance:
    """What the design says about seed-to-seed variance (see module docstring, step 3)."""

    pooled: float  # pooled within-cell variance of run rates (episodes included)
    episode_part: float  # the part of it the episodes explain
    df: int  # degrees of freedom behind ``pooled``; 0 = not observed, ``prior`` used
    prior_sd: float = DEFAULT_SEED_SD
    prior_source: str = "ablate default"

    @property
    def sd(self) -> float:
        if self.df == 0:
            return self.prior_sd
        return float(np.sqrt(max(self.pooled - self.episode_part, 0.0)))

    def describe(self) -> str:
        pp = 100 * self.sd
        if self.df == 0:
            return (
                f"seed-to-seed SD not observable with one seed per cell; assumed {pp:.1f} pp "
                f"({self.prior_source})"
            )
        return f"seed-to-seed SD estimated at {pp:.1f} pp ({self.df} df, pooled over cells)"

    def draws(self, reps: int, rng: np.random.Generator) -> np.ndarray:
        """(reps,) seed variances: the estimate's uncertainty propagated (scaled inverse chi2)."""
        if self.df == 0:
            return np.full(reps, self.prior_sd**2)
        total = self.df * self.pooled / rng.chisquare(self.df, size=reps)
        return np.maximum(total - self.episode_part, 0.0)


def estimate_seed_variance(
    evidence: Evidence,
    best_k: int | None,
    prior_sd: float = DEFAULT_SEED_SD,
    prior_source: str = "ablate default",
) -> SeedVariance:
    """Pool the within-cell variance of run rates over every measured cell with >= 2 seeds."""
    ss, df, episode_part = 0.0, 0, 0.0
    for tasks in evidence.values():
        for runs in tasks.values():
            measured = [r for r in runs if r.fixed is None and r.evaluations]
            if len(measured) < 2:
                continue
            rates = np.array([r.point(best_k) for r in measured])
            n_eff = np.array([_effective_episodes(r, best_k) for r in measured])
            ss += float(((rates - rates.mean()) ** 2).sum())
            df += len(measured) - 1
            binomial = rates * (1 - rates) / np.maximum(n_eff - 1, 1)
            episode_part += float(binomial.mean()) * (len(measured) - 1)
    if df == 0:
        return SeedVariance(0.0, 0.0, 0, prior_sd, prior_source)
    return SeedVariance(ss / df, episode_part / df, df, prior_sd, prior_source)


def _effective_episodes(run: RunEvidence, best_k: int | None) -> int:
    used = len(run.evaluations) if best_k is None else min(best_k, len(run.evaluations))
    return max(run.episodes * (1 if best_k is None else used), 1)


@dataclass
class TaskDelta:
    task: str
    point: float
    low: float
    high: float
    p_value: float  # two-sided, from the replicates
    verdict: str = "not resolved"


@dataclass
class DeltaResult:
    """Paired difference X - Y (fractions), overall and per task, with Holm-adjusted verdicts."""

    interval: Interval
    verdict: str
    tasks: list[TaskDelta] = field(default_factory=list)

    def count(self, verdict: str) -> int:
        return sum(1 for t in self.tasks if t.verdict == verdict)


def verdict(low: float, high: float) -> str:
    """better / worse when the 95% interval excludes 0, else not resolved."""
    if low > 0:
        return "better"
    if high < 0:
        return "worse"
    return "not resolved"


def holm(p_values: Sequence[float]) -> list[float]:
    """Holm step-down adjusted p-values (family-wise error over the given tests)."""
    order = np.argsort(p_values)
    m, running, out = len(p_values), 0.0, [1.0] * len(p_values)
    for rank, i in enumerate(order):
        running = max(running, min(1.0, (m - rank) * p_values[i]))
        out[i] = running
    return out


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
        shared_seed_effect: bool = False,
        reps: int = 2000,
        seed: int = 0,
        confidence: float = 0.95,
    ) -> None:
        self.evidence, self.tasks, self.best_k = evidence, list(tasks), best_k
        self.seed_variance, self.reps, self.seed = seed_variance, reps, seed
        self.confidence, self.resample_tasks = confidence, resample_tasks
        self.shared_seed_effect = shared_seed_effect  # mixed training: one run serves all tasks
        self._shared_z: dict[str, np.ndarray] = {}
        cats = categories or {}
        strata: dict[str, list[int]] = {}
        for i, t in enumerate(self.tasks):
            strata.setdefault(cats.get(t, ""), []).append(i)
        self._strata = list(strata.values())
        self._pairs: dict[tuple[str, str], dict[int, tuple[np.ndarray, np.ndarray]]] = {}

    @property
    def method(self) -> str:
        tasks = "tasks resampled within categories" if self.resample_tasks else "tasks fixed"
        shared = "; one seed effect per run across its tasks (mixed training)"
        return f"{METHOD}; {tasks}; {self.seed_variance.describe()}" + (
            shared if self.shared_seed_effect else ""
        )

    # ------------------------------------------------------------------ replicate machinery
    def _rng(self, *names: str) -> np.random.Generator:
        """A generator per statistic, so adding a variant never changes another's interval."""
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
    def _sigma2(self) -> np.ndarray:
        return self.seed_variance.draws(self.reps, self._rng("sigma"))

    def _cell(self, draws: list[np.ndarray], rng, fixed: bool, side: str) -> np.ndarray:
        """(reps, S) per-run scores of one cell, shifted together by the seed noise.

        Per-task training: every task's runs have seed effects of their own. Mixed training:
        one run serves every task, so a side's seed effect is one draw shared by its tasks.
        """
        runs = np.stack(draws, axis=1)
        if fixed:
            return runs
        if self.shared_seed_effect:
            z = self._shared_z.setdefault(
                side, self._rng("seed effect", side).standard_normal(self.reps)
            )
        else:
            z = rng.standard_normal(self.reps)
        shift = z * np.sqrt(self._sigma2 / runs.shape[1])
        return np.clip(runs + shift[:, None], 0.0, 1.0)

    def _is_fixed(self, runs: Sequence[RunEvidence]) -> bool:
        return all(r.fixed is not None for r in runs)

    @cached_property
    def _single(self) -> dict[str, list[np.ndarray | None]]:
        """label -> per task (reps, S) replicate scores, or None where the label has no run."""
        out: dict[str, list[np.ndarray | None]] = {}
        for label, by_task in self.evidence.items():
            rng = self._rng("single", label)
            cells: list[np.ndarray | None] = []
            for task in self.tasks:
                runs = list(by_task.get(task, ()))
                if not runs:
                    cells.append(None)
                    continue
                draws = [run_draws(r, self.best_k, self.reps, rng)[0] for r in runs]
                cells.append(self._cell(draws, rng, self._is_fixed(runs), f"single/{label}"))
            out[label] = cells
        return out

    def _interval(self, point: float, values: np.ndarray) -> Interval:
        if not np.isfinite(point) or values.size == 0:
            return Interval(float("nan"), float("nan"), float("nan"), self.method)
        tail = (1 - self.confidence) / 2 * 100
        low, high = np.percentile(values, [tail, 100 - tail])
        return Interval(point, float(low), float(high), self.method)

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
        return [i for i, c in enumerate(self._single.get(label, [])) if c is not None]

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
        return self._interval(point, self._gather(self._single[label], present, replicate_of))

    def task(self, label: str, task: str) -> Interval:
        """The task's mean over seeds with episodes and seeds as sources of uncertainty."""
        i = self.tasks.index(task)
        cell = self._single.get(label, [None] * len(self.tasks))[i]
        if cell is None:
            return self._interval(float("nan"), np.array([]))
        return self._interval(self._cell_point(self.evidence[label][task]), cell.mean(axis=1))

    def _points(self, label: str, present: Sequence[int]) -> list[np.ndarray]:
        """Per present task, the observed scores of the label's runs (rule applied)."""
        runs = self.evidence[label]
        return [np.array([r.point(self.best_k) for r in runs[self.tasks[i]]]) for i in present]

    def _cell_point(self, runs: Sequence[RunEvidence]) -> float:
        return float(np.mean([r.point(self.best_k) for r in runs]))

    def _paired_cells(self, x: str, y: str) -> dict[int, tuple[np.ndarray, np.ndarray]]:
        """Per shared task: (reps, Sx) and (reps, Sy) scores, runs paired by seed number."""
        if (x, y) not in self._pairs:
            self._pairs[(x, y)] = self._draw_pairs(x, y)
        return self._pairs[(x, y)]

    def _draw_pairs(self, x: str, y: str) -> dict[int, tuple[np.ndarray, np.ndarray]]:
        rng = self._rng("paired", x, y)
        out: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        for i, task in enumerate(self.tasks):
            xs = list(self.evidence.get(x, {}).get(task, ()))
            ys = list(self.evidence.get(y, {}).get(task, ()))
            if not xs or not ys:
                continue
            partners = {r.seed: r for r in ys}
            xd, yd, used = [], [], set()
            for run in xs:
                partner = partners.get(run.seed)
                fixed = run.fixed is not None or (partner is not None and partner.fixed is not None)
                if partner is None or fixed:
                    xd.append(run_draws(run, self.best_k, self.reps, rng)[0])
                    continue
                a, b = run_draws(run, self.best_k, self.reps, rng, partner)
                xd.append(a)
                yd.append(b)
                used.add(run.seed)
            yd += [run_draws(r, self.best_k, self.reps, rng)[0] for r in ys if r.seed not in used]
            out[i] = (
                self._cell(xd, rng, self._is_fixed(xs), f"pair/{x}/{y}/x"),
                self._cell(yd, rng, self._is_fixed(ys), f"pair/{x}/{y}/y"),
            )
        return out

    def delta(self, x: str, y: str) -> DeltaResult | None:
        """Paired X - Y on the tasks both have; per-task verdicts Holm-adjusted over tasks."""
        cells = self._paired_cells(x, y)
        if not cells:
            return None
        present = sorted(cells)
        diff = [None] * len(self.tasks)
        for i in present:
            xa, ya = cells[i]
            diff[i] = (xa.mean(axis=1) - ya.mean(axis=1))[:, None]
        points = {
            i: self._cell_point(self.evidence[x][self.tasks[i]])
            - self._cell_point(self.evidence[y][self.tasks[i]])
            for i in present
        }
        overall = self._interval(
            float(np.mean(list(points.values()))), self._gather(diff, present, _mean_of_cells)
        )
        per_task = []
        for i in present:
            d = diff[i][:, 0]
            p = min(1.0, 2 * min(float((d <= 0).mean()), float((d >= 0).mean())))
            ci = self._interval(points[i], d)
            per_task.append(TaskDelta(self.tasks[i], points[i], ci.low, ci.high, p))
        for t, adjusted in zip(per_task, holm([t.p_value for t in per_task]), strict=True):
            if adjusted < 1 - self.confidence:
                t.verdict = "better" if t.point > 0 else "worse"
        return DeltaResult(overall, verdict(overall.low, overall.high), per_task)

    def probability_of_improvement(self, x: str, y: str, point: float) -> Interval:
        """P(X > Y) over runs, averaged over the shared tasks (ties count half)."""
        cells = self._paired_cells(x, y)
        if not cells:
            return self._interval(float("nan"), np.array([]))
        present = sorted(cells)
        poi = [None] * len(self.tasks)
        for i in present:
            poi[i] = poi_per_task(*cells[i])[:, None]
        return self._interval(point, self._gather(poi, present, _mean_of_cells))


def _mean_of_cells(cells: list[np.ndarray]) -> np.ndarray:
    """(reps,) unweighted mean over tasks of the per-task mean over runs."""
    return np.mean(np.stack([c.mean(axis=1) for c in cells], axis=1), axis=1)


def _iqm_of_cells(cells: list[np.ndarray]) -> np.ndarray:
    return trim_mean(np.concatenate(cells, axis=1), 0.25, axis=1)
