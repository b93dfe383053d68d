"""What a difference's replicates say: its interval's verdict, its p-value, and the Holm
adjustment over a family of differences (the tasks of a Δ, or the variants of an axis)."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from ablate.report.stats import Interval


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
    p_value: float = 1.0  # two-sided, overall, from the replicates (for family adjustment)
    paired: bool = True  # False when a side has no per-episode records (unpaired draws)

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


def p_value(draws: np.ndarray) -> float:
    """Two-sided: twice the smaller share of replicates on either side of 0."""
    return min(1.0, 2 * min(float((draws <= 0).mean()), float((draws >= 0).mean())))
