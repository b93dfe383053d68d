"""Point estimates (Agarwal et al. 2021, "rliable") and closed-form binomial intervals.

Scores are given per task as a 1-D array of per-run success fractions (runs = seeds), so tasks
with a missing seed are allowed. Point estimates use ``rliable.metrics`` (IQM, probability of
improvement); ``rliable.library``'s bootstrap is not used (it imports ``arch``, which fails to
import under pandas 3), and a bootstrap over runs could not carry the episode-level
uncertainty anyway: intervals come from :mod:`ablate.report.uncertainty`. The closed form here
(Jeffreys) serves single-run cells.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from rliable import metrics as rl_metrics
from scipy.stats import beta


@dataclass(frozen=True)
class Interval:
    """A point estimate with its interval and the method that made it."""

    point: float
    low: float
    high: float
    method: str


def median_half_width(intervals: Sequence[Interval]) -> float:
    """The median of the intervals' half-widths: what a design resolves (a fraction)."""
    return float(np.median([(ci.high - ci.low) / 2 for ci in intervals]))


def _raw(columns: Sequence[np.ndarray]) -> list[np.ndarray]:
    """Per-task float arrays without NaNs (empty arrays kept, so indices still align)."""
    arrays = [np.asarray(c, dtype=float) for c in columns]
    return [a[np.isfinite(a)] for a in arrays]


def _clean(columns: Sequence[np.ndarray]) -> list[np.ndarray]:
    return [c for c in _raw(columns) if c.size]


def mean_score(columns: Sequence[np.ndarray]) -> float:
    """Unweighted mean over tasks of the per-task mean over runs (the tables' average)."""
    cols = _clean(columns)
    return float(np.mean([c.mean() for c in cols])) if cols else float("nan")


def iqm(columns: Sequence[np.ndarray]) -> float:
    """Interquartile mean over all (run, task) scores, as rliable.metrics.aggregate_iqm."""
    cols = _clean(columns)
    return float(rl_metrics.aggregate_iqm(np.concatenate(cols))) if cols else float("nan")


def probability_of_improvement(x: Sequence[np.ndarray], y: Sequence[np.ndarray]) -> float:
    """P(X > Y) averaged over tasks (ties count half), per rliable; x[m], y[m] are task m."""
    probs = [
        rl_metrics.probability_of_improvement(
            np.asarray(a, float).reshape(-1, 1), np.asarray(b, float).reshape(-1, 1)
        )
        for a, b in zip(x, y, strict=True)
    ]
    return float(np.mean(probs)) if probs else float("nan")


def poi_per_task(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """(reps,) P(X > Y) for (reps, nx) and (reps, ny) samples; ties count half (Mann-Whitney)."""
    diff = x[:, :, None] - y[:, None, :]
    return ((diff > 0).mean(axis=(1, 2)) + 0.5 * (diff == 0).mean(axis=(1, 2))).astype(float)


JEFFREYS_METHOD = "Jeffreys interval over the run's episodes"


def jeffreys_interval(k: int, n: int, confidence: float = 0.95) -> Interval:
    """Equal-tailed Beta(k + 1/2, n - k + 1/2) interval of a success rate (k of n episodes)."""
    tail = (1 - confidence) / 2
    low = 0.0 if k == 0 else float(beta.ppf(tail, k + 0.5, n - k + 0.5))
    high = 1.0 if k == n else float(beta.ppf(1 - tail, k + 0.5, n - k + 0.5))
    return Interval(k / n, low, high, JEFFREYS_METHOD)
