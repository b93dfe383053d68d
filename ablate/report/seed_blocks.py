"""Seed as a block: how much of the seed-to-seed spread the variants of one seed share.

Variants trained from one seed share its data order, evaluation states and (core_policy.streams)
every random number they can. A run's true success is then modelled as

    mu_v + b_s + i_vs

with ``b_s`` the seed's effect, common to every variant of seed s, and ``i_vs`` the seed x
variant interaction. A variant's mean over S seeds keeps the whole seed variance
(Var b + Var i) / S; a paired Δ between two variants over the same seeds keeps only the
interaction's part, 2 Var i / S, because b_s cancels.

Var i is estimated from the study itself: per task (per-task training) or per policy (mixed
training: the policy's mean over its tasks), the variants x seeds table of run means is fit by
an additive model (variant + seed) on the cells it has, so a variant missing at some seed is
still analysed; its residual mean square, with N - V - S + 1 degrees of freedom ((V-1)(S-1)
when the table is complete), estimates Var i plus the runs' own episode noise. That noise part
is estimated from the variants x seeds x states table of outcomes (its three-way residual: what
the runs' own luck leaves after the shared states, the variants' state effects and the seeds'
shared noise, the same common random numbers included), and subtracted. Tables are pooled over
the tasks and the study's variants: pooling assumes one interaction variance for every
variant. A variant whose residuals say otherwise (an F test of its share of the residual sum of
squares against the rest's, p < 0.1: a preliminary test at a liberal level, since pooling is
what can under-cover) gets its own estimate, bias-corrected for what the seeds' means take from
it, or the pooled one if larger, and is named in the caption; a variant with fewer than 2
degrees of freedom of its own (two seeds of a mixed policy) cannot be told apart, and says so
by not being tested. With one seed per variant nothing of it can be seen: the
report then keeps the conservative assumption that variants of a seed share nothing.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.stats import f as f_dist

from ablate.report.run_draws import Evidence, RunEvidence, task_states

HETEROGENEITY_P = 0.1  # the preliminary test's level (a liberal one: pooling is the risk)
MIN_OWN_DF = 2  # degrees of freedom a variant's own estimate needs (two seeds give one per task)


@dataclass(frozen=True)
class Interaction:
    """The pooled interaction estimate of one level (cells, or policies in mixed training)."""

    ss: float  # residual sum of squares of the run means' additive fits, pooled
    df: int
    noise: float  # the runs' own episode noise in a run mean (subtracted)
    tables: int

    @property
    def ms(self) -> float:
        return self.ss / self.df

    @property
    def value(self) -> float:
        return max(self.ms - self.noise, 0.0)

    def draws(self, reps: int, rng: np.random.Generator) -> np.ndarray:
        """(reps,) variances with the estimate's own uncertainty (scaled inverse chi2)."""
        chi2 = rng.chisquare(self.df, size=reps)
        return np.maximum(self.ss / chi2 - self.noise, 0.0)


@dataclass
class _Tables:
    """What one level's tables pooled: residual SS and df, and each variant's share."""

    ss: float = 0.0
    df: float = 0.0
    noise_sum: float = 0.0
    noise_n: int = 0
    tables: int = 0
    by_label: dict[str, list[float]] = field(default_factory=dict)  # label -> [ss, df]
    # label -> [sum over tables of its unbiased own variance estimate x its df, its df]
    own: dict[str, list[float]] = field(default_factory=dict)

    def estimate(self) -> Interaction | None:
        if self.df < 1:
            return None
        noise = self.noise_sum / self.noise_n if self.noise_n else 0.0
        return Interaction(self.ss, round(self.df), noise, self.tables)

    def heterogeneous(self) -> dict[str, Interaction]:
        """Variants whose residuals are too large for the pooled estimate (see the module
        docstring), each with its own estimate: never smaller than the pooled one."""
        pooled = self.estimate()
        out: dict[str, Interaction] = {}
        if pooled is None:
            return out
        for label, (ss, df) in self.by_label.items():
            rest_ss, rest_df = self.ss - ss, self.df - df
            if df <= 0 or rest_df <= 0 or rest_ss <= 0:
                continue
            total, own_df = self.own.get(label, (0.0, 0.0))
            if own_df < MIN_OWN_DF:  # too few seeds to see a variant's own interaction
                continue
            p = float(f_dist.sf((ss / df) / (rest_ss / rest_df), df, rest_df))
            if p < HETEROGENEITY_P:
                own_df = round(own_df)
                own = Interaction(max(total, 0.0), own_df, pooled.noise, 1)
                out[label] = own if own.ms >= pooled.ms else pooled
        return out


@dataclass(frozen=True)
class BlockEstimate:
    """The seed x variant interaction of a study: per cell, and per policy (mixed training)."""

    cell: Interaction | None
    policy: Interaction | None = None
    heterogeneous: dict[str, Interaction] = field(default_factory=dict)
    variants: int = 0
    seeds: int = 0

    @property
    def level(self) -> Interaction | None:
        """The estimate a Δ over tasks rests on: per policy in mixed training, else per cell."""
        return self.policy if self.policy is not None else self.cell


def _additive_fit(y: dict[tuple[str, int], float]) -> tuple[dict[tuple[str, int], float], int]:
    """Residuals of mean + variant + seed fit by least squares on the cells present; df."""
    labels = sorted({k[0] for k in y})
    seeds = sorted({k[1] for k in y})
    if len(labels) < 2 or len(seeds) < 2:
        return {}, 0
    cells = list(y)
    x = np.zeros((len(cells), len(labels) + len(seeds) - 1))
    for row, (label, seed) in enumerate(cells):
        x[row, labels.index(label)] = 1.0
        if seeds.index(seed):
            x[row, len(labels) + seeds.index(seed) - 1] = 1.0
    values = np.array([y[c] for c in cells])
    coef, *_ = np.linalg.lstsq(x, values, rcond=None)
    rank = np.linalg.matrix_rank(x)
    resid = values - x @ coef
    return dict(zip(cells, resid.tolist(), strict=True)), len(cells) - rank


def _noise(outcomes: dict[tuple[str, int], np.ndarray]) -> float | None:
    """The runs' own episode noise in a run mean: the three-way residual mean square of the
    (variants x seeds x states) outcome table over n, on its complete part (the variants met
    at every seed of the others), or None when that part is too small."""
    labels = sorted({k[0] for k in outcomes})
    seeds = sorted({k[1] for k in outcomes})
    full = [s for s in seeds if all((v, s) in outcomes for v in labels)]
    keep = labels
    if len(full) < 2:  # drop the variants with missing seeds instead
        keep = [v for v in labels if all((v, s) in outcomes for s in seeds)]
        full = seeds
    if len(keep) < 2 or len(full) < 2:
        return None
    table = np.stack([np.stack([outcomes[(v, s)] for s in full]) for v in keep])  # (V, S, n)
    table = table[:, :, np.isfinite(table).all(axis=(0, 1))]
    v, s, n = table.shape
    if n < 2:
        return None
    m = table.mean
    resid = (
        table
        - m(axis=2, keepdims=True)
        - m(axis=1, keepdims=True)
        - m(axis=0, keepdims=True)
        + m(axis=(1, 2), keepdims=True)
        + m(axis=(0, 2), keepdims=True)
        + m(axis=(0, 1), keepdims=True)
        - m()
    )
    ms = float((resid**2).sum()) / ((v - 1) * (s - 1) * (n - 1))
    return ms / n


def _add_table(
    acc: _Tables,
    points: dict[tuple[str, int], float],
    outcomes: dict[tuple[str, int], np.ndarray],
) -> None:
    resid, df = _additive_fit(points)
    if df < 1:
        return
    noise = _noise(outcomes)
    if noise is None:
        return
    ss = sum(r * r for r in resid.values())
    acc.ss += ss
    acc.df += df
    acc.noise_sum += noise
    acc.noise_n += 1
    acc.tables += 1
    cells = len(resid)
    labels = {label for label, _ in resid}
    v = len(labels)
    pooled = ss / df
    for (label, _), r in resid.items():
        share = acc.by_label.setdefault(label, [0.0, 0.0])
        share[0] += r * r
        share[1] += df / cells  # the variant's part of the table's degrees of freedom
    for label in labels:
        mine = [r * r for (lab, _), r in resid.items() if lab == label]
        if len(mine) < 2:
            continue
        # A variant's residuals carry (1 - 1/V) of its own interaction and 1/V of every
        # other's (through the seed means): undone here, so that its own estimate is not
        # pulled towards the others' (E[SS_v] = (S_v - 1)((1 - 1/V)^2 s_v^2 + (V - 1) s^2 / V^2)).
        s_v = len(mine) - 1
        own = (sum(mine) / s_v - (v - 1) * pooled / v**2) / (1 - 1 / v) ** 2
        acc_own = acc.own.setdefault(label, [0.0, 0.0])
        acc_own[0] += own * s_v
        acc_own[1] += s_v


def _usable(runs) -> list[RunEvidence]:
    return [r for r in runs if r.fixed is None and r.evaluations and r.has_outcomes]


def estimate_blocks(evidence: Evidence, best_k: int | None, mixed: bool) -> BlockEstimate | None:
    """The study's seed x variant interaction (module docstring); None when no table has two
    variants with two seeds in common."""
    cell_acc, policy_acc = _Tables(), _Tables()
    tasks = sorted({t for by_task in evidence.values() for t in by_task})
    labels = [lab for lab, by_task in evidence.items() if any(_usable(r) for r in by_task.values())]
    policy_points: dict[tuple[str, int], list[float]] = {}
    policy_outcomes: dict[tuple[str, int], list[np.ndarray]] = {}
    seeds_seen: set[int] = set()
    for task in tasks:
        runs = {lab: _usable(evidence[lab].get(task, ())) for lab in labels}
        states = task_states([r for rs in runs.values() for r in rs])
        points, outcomes = {}, {}
        for lab, rs in runs.items():
            for r in rs:
                points[(lab, r.seed)] = r.point(best_k)
                outcomes[(lab, r.seed)] = r.state_outcomes(states, best_k)
                policy_points.setdefault((lab, r.seed), []).append(points[(lab, r.seed)])
                policy_outcomes.setdefault((lab, r.seed), []).append(outcomes[(lab, r.seed)])
                seeds_seen.add(r.seed)
        _add_table(cell_acc, points, outcomes)
    if mixed:  # one policy per (variant, seed): its mean over every task it was evaluated on
        whole = {k: v for k, v in policy_points.items() if len(v) == len(tasks)}
        _add_table(
            policy_acc,
            {k: float(np.mean(v)) for k, v in whole.items()},
            {k: np.concatenate(policy_outcomes[k]) for k in whole},  # the policy's states
        )
    cell, policy = cell_acc.estimate(), policy_acc.estimate() if mixed else None
    if cell is None and policy is None:
        return None
    level = policy_acc if mixed and policy is not None else cell_acc
    return BlockEstimate(
        cell, policy, level.heterogeneous(), variants=len(labels), seeds=len(seeds_seen)
    )
