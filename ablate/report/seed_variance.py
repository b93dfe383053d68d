"""Seed-to-seed variance of a run's true success, estimated from the study itself.

Runs of one cell (variant x task) met the same evaluation states, so their outcomes form a
seeds x states table. A two-way analysis of variance splits it: the spread of the runs' means
over seeds (each seed's mean over the same states) is the seed variance plus the part of each
run's own luck at each state, and that part is the table's residual mean square over n
(``MS_E / n``). The spread of state difficulty is *not* in it: every seed met the same states.
(Subtracting each run's binomial variance instead, as a rate's p(1-p)/(n-1), also subtracts
the spread of state difficulty, which underestimates the seed variance and, with it, every
interval.)

Per-task training pools the cells' estimates: one policy per cell and seed, S - 1 degrees of
freedom each. Mixed training trains one policy per seed for every task, so a seed's effect is
largely shared by its tasks: the variance of a *policy's* mean over all its tasks and states is
estimated the same way (seeds x (task, state) table), with S - 1 degrees of freedom per
variant, never per task cell; the per-cell variance (shared plus task-specific parts) uses the
same degrees of freedom. With one seed per cell nothing is observable and a stated prior is
used (``DEFAULT_SEED_SD``): the caption says so, and such intervals under-cover when the true
seed SD is larger than the prior.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ablate.report.run_draws import Evidence, RunEvidence, task_states
from ablate.report.seed_blocks import BlockEstimate, estimate_blocks
from ablate.rules import DEFAULT_SEED_SD


@dataclass(frozen=True)
class VarianceEstimate:
    """Between-seed variance of run means (``between``) less the runs' own luck
    (``episode_part``), with ``df`` degrees of freedom behind ``between``."""

    between: float
    episode_part: float
    df: int
    parts: int = 1  # how many cells (or policies) the estimate pools

    @property
    def value(self) -> float:
        return max(self.between - self.episode_part, 0.0)

    def draws(self, reps: int, rng: np.random.Generator, chi2: np.ndarray | None = None):
        """(reps,) variances with the estimate's own uncertainty (scaled inverse chi2);
        ``chi2`` (reps,) shares one chi-square draw between estimates with the same df."""
        chi2 = rng.chisquare(self.df, size=reps) if chi2 is None else chi2
        return np.maximum(self.df * self.between / chi2 - self.episode_part, 0.0)


@dataclass(frozen=True)
class SeedVariance:
    """What the design says about seed-to-seed variance; ``cell`` is per task cell, ``policy``
    (mixed training) the variance of one policy's mean over all its tasks."""

    cell: VarianceEstimate | None
    policy: VarianceEstimate | None = None
    prior_sd: float = DEFAULT_SEED_SD
    prior_source: str = "ablate default"
    mixed: bool = False  # one policy per seed serves every task
    blocks: BlockEstimate | None = None  # the seed x variant interaction (seed_blocks.py)
    independent: bool = False  # blocks set aside on purpose (report --independent-seeds)

    @property
    def df(self) -> int:
        return self.cell.df if self.cell else 0

    @property
    def sd(self) -> float:
        return float(np.sqrt(self.cell.value)) if self.cell else self.prior_sd

    def describe(self) -> str:
        if self.cell is None:
            return (
                f"seed-to-seed SD not observable with one seed per cell; assumed "
                f"{100 * self.prior_sd:.1f} pp ({self.prior_source}), so the intervals "
                f"under-cover if the real seed SD is larger"
            ) + self.describe_blocks()
        n = self.cell.parts
        by = (
            "by policy: one per seed and variant, mixed training"
            if self.mixed
            else f"pooled over {n} cell{'' if n == 1 else 's'} (variant × task)"
        )
        text = f"seed-to-seed SD estimated at {100 * self.sd:.1f} pp ({self.df} df {by})"
        if self.policy is not None:
            text += f"; {100 * np.sqrt(self.policy.value):.1f} pp for a policy's mean over tasks"
        return text + self.describe_blocks()

    @property
    def level_value(self) -> float:
        """The seed variance a Δ over tasks meets: per policy (mixed), else per cell."""
        est = self.policy if self.policy is not None else self.cell
        return est.value if est is not None else self.prior_sd**2

    def correlation(self) -> float | None:
        """The estimated correlation of two variants' run means at one seed (None: unknown)."""
        level = self.blocks.level if self.blocks is not None else None
        if level is None or self.level_value <= 0:
            return None
        return float(min(max(1.0 - level.value / self.level_value, 0.0), 1.0))

    def describe_blocks(self) -> str:
        """What the report assumes of the variants of one seed, for every caption."""
        level = self.blocks.level if self.blocks is not None else None
        if level is None:
            why = (
                "--independent-seeds"
                if self.independent
                else "the seed x variant interaction is not observable here"
            )
            return (
                f"; variants of one seed are assumed to share no seed effect ({why}), so each "
                f"Δ keeps both variants' whole seed variance"
            )
        rho = self.correlation()
        text = (
            f"; seeds as blocks: a Δ keeps the seed x variant interaction only, estimated at "
            f"{100 * np.sqrt(level.value):.1f} pp ({level.df} df)"
        )
        if rho is not None:
            text += f", a correlation of {rho:.2f} between two variants of one seed"
        odd = sorted(self.blocks.heterogeneous) if self.blocks else []
        if odd:
            text += f"; {', '.join(odd)}: interaction larger than the others', its own estimate"
        return text

    def interaction_draws(
        self,
        reps: int,
        rng: np.random.Generator,
        tasks: int,
        label: str,
        totals: tuple[np.ndarray, np.ndarray],
    ) -> tuple[np.ndarray, np.ndarray]:
        """(shared, task-specific) seed x variant interaction variance per replicate for
        ``label``: all of the seed variance (``totals``) when it is not observable. Drawn from
        its own estimate and never capped by the whole variance's draws (two noisy estimates
        of one quantity at low correlation: a cap would cut the interaction's upper tail);
        the block part is what the whole variance leaves, at least 0."""
        shared_tot, specific_tot = totals
        blocks = self.blocks
        level = blocks.level if blocks is not None else None
        if blocks is None or level is None:
            return shared_tot, specific_tot
        own = blocks.heterogeneous.get(label, level)
        chi2 = rng.chisquare(own.df, size=reps)
        drawn = np.maximum(own.ms * own.df / chi2 - own.noise, 0.0)
        if not self.mixed or blocks.policy is None:
            return np.zeros(reps), drawn
        # One draw for both levels, as for the whole seed variance: they rest on the same
        # policies, and independent draws would often invent a task-specific part.
        cell = (
            np.maximum(blocks.cell.ms * own.df / chi2 - blocks.cell.noise, 0.0)
            if blocks.cell is not None
            else drawn
        )
        t = max(tasks, 2)
        specific = np.minimum(np.maximum(cell - drawn, 0.0) * t / (t - 1), t * drawn)
        return np.maximum(drawn - specific / t, 0.0), specific

    def draws(
        self, reps: int, rng: np.random.Generator, tasks: int
    ) -> tuple[np.ndarray, np.ndarray]:
        """(shared, task-specific) seed variances per replicate, each (reps,).

        A cell's seed shift is shared + task-specific; a mean over ``tasks`` tasks of one
        policy then has variance shared + task-specific / tasks = the policy-level variance.
        Per-task training has no shared part; a one-seed mixed design shares the prior.
        """
        zero = np.zeros(reps)
        if self.cell is None:
            prior = np.full(reps, self.prior_sd**2)
            return (prior, zero) if self.mixed else (zero, prior)
        chi2 = rng.chisquare(self.cell.df, size=reps)
        cell = self.cell.draws(reps, rng, chi2)
        if self.policy is None:
            return (cell, zero) if self.mixed else (zero, cell)
        # One draw for both: they rest on the same policies, and independent heavy-tailed
        # draws would often put the task-specific part above the whole policy-level one.
        policy = self.policy.draws(reps, rng, chi2)
        # The policy-level estimate fixes the variance of a mean over the tasks (shared +
        # specific / t); the cells say how much of it is task-specific, never more than all.
        t = max(tasks, 2)
        specific = np.minimum(np.maximum(cell - policy, 0.0) * t / (t - 1), t * policy)
        return np.maximum(policy - specific / t, 0.0), specific


def _two_way(table: np.ndarray) -> tuple[float, float]:
    """(S, n) outcomes of S seeds on the same n states -> (variance of the seed means over
    seeds, residual mean square / n)."""
    s, n = table.shape
    means = table.mean(axis=1)
    resid = table - means[:, None] - table.mean(axis=0)[None, :] + table.mean()
    ms_e = float((resid**2).sum()) / ((s - 1) * (n - 1)) if n > 1 else 0.0
    return float(means.var(ddof=1)), ms_e / n


def _cell_table(runs: list[RunEvidence], best_k: int | None) -> np.ndarray | None:
    """(S, n) per-seed outcomes on the states every run met, or None if they are unknown."""
    if len(runs) < 2 or not all(r.has_outcomes for r in runs):
        return None
    states = task_states(runs)
    table = np.stack([r.state_outcomes(states, best_k) for r in runs])
    shared = np.isfinite(table).all(axis=0)
    return table[:, shared] if shared.sum() >= 2 else None


def _binomial_fallback(runs: list[RunEvidence], best_k: int | None) -> tuple[float, float]:
    """Runs without per-episode records: between-seed variance less the binomial part."""
    rates = np.array([r.point(best_k) for r in runs])
    n_eff = np.array([len(r.selected(best_k)) * max(r.episodes, 1) for r in runs])
    binomial = rates * (1 - rates) / np.maximum(n_eff - 1, 1)
    return float(rates.var(ddof=1)), float(binomial.mean())


def _pool(parts: list[tuple[float, float, int]]) -> VarianceEstimate | None:
    df = sum(d for _, _, d in parts)
    if df == 0:
        return None
    return VarianceEstimate(
        sum(b * d for b, _, d in parts) / df,
        sum(e * d for _, e, d in parts) / df,
        df,
        sum(1 for _, _, d in parts if d),
    )


def _measured(runs) -> list[RunEvidence]:
    return [r for r in runs if r.fixed is None and r.evaluations]


def estimate_seed_variance(
    evidence: Evidence,
    best_k: int | None,
    prior_sd: float = DEFAULT_SEED_SD,
    prior_source: str = "ablate default",
    mixed: bool = False,
) -> SeedVariance:
    """Seed variance of the study's measured runs (see the module docstring)."""
    cells: list[tuple[float, float, int]] = []
    policies: list[tuple[float, float, int]] = []
    policy_df = 0  # one per seed and variant beyond the first: what mixed training observes
    for by_task in evidence.values():
        tables: list[np.ndarray] = []
        seeds = 0
        for runs in by_task.values():
            measured = sorted(_measured(runs), key=lambda r: r.seed)
            seeds = max(seeds, len(measured))
            if len(measured) < 2:
                continue
            table = _cell_table(measured, best_k)
            between, part = (
                _binomial_fallback(measured, best_k) if table is None else _two_way(table)
            )
            cells.append((between, part, len(measured) - 1))
            if table is not None and (not tables or table.shape[0] == tables[0].shape[0]):
                tables.append(table)
        policy_df += max(seeds - 1, 0)
        if mixed and tables:
            between, part = _two_way(np.concatenate(tables, axis=1))
            policies.append((between, part, tables[0].shape[0] - 1))
    cell = _pool(cells)
    blocks = estimate_blocks(evidence, best_k, mixed) if cell is not None else None
    if not mixed or cell is None:
        return SeedVariance(cell, None, prior_sd, prior_source, mixed, blocks)
    # Degrees of freedom by policy: the cells of one policy share its seed effect.
    cell = VarianceEstimate(cell.between, cell.episode_part, policy_df, cell.parts)
    policy = _pool(policies)
    if policy is not None:
        policy = VarianceEstimate(policy.between, policy.episode_part, policy_df, policy.parts)
    return SeedVariance(cell, policy, prior_sd, prior_source, mixed, blocks)


def without_blocks(sv: SeedVariance) -> SeedVariance:
    """The same estimate with the variants of a seed treated as sharing nothing (the method
    before seeds were blocks; ``ablate report --independent-seeds`` shows it beside)."""
    import dataclasses

    return dataclasses.replace(sv, blocks=None, independent=True)
