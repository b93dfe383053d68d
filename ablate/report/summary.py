"""The per-axis summary: overall success, intervals, deltas and cost of every variant.

One section per ablation axis; the baseline and the full method head every section so each
block reads on its own, as the paper's per-axis tables do. Comparisons with the baseline use
only the tasks both have, so an unfinished variant is never credited or blamed for tasks it
has not been evaluated on.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace

import numpy as np
import pandas as pd

from ablate.report import stats
from ablate.report.formatting import (
    span,
)
from ablate.report.tables import Cell, group_cell, per_seed_values
from ablate.report.uncertainty import DeltaResult, Posterior, holm


@dataclass(frozen=True)
class ColumnInfo:
    """What the report knows about one table column (a variant, measured or published)."""

    label: str
    variant: str
    axis: str
    imported: bool
    params: int | None


@dataclass
class SummaryRow:
    axis: str
    info: ColumnInfo
    role: str  # baseline | method | variant
    success: Cell
    tasks: int
    total_tasks: int
    mean_ci: stats.Interval
    iqm_ci: stats.Interval
    delta: DeltaResult | None = None  # paired difference vs the baseline (fractions)
    delta_method: DeltaResult | None = None  # paired difference vs the study's method
    poi: stats.Interval | None = None
    overhead: int | None = None
    overhead_pct: float | None = None
    seeds: int = 0  # distinct seeds among the label's selected results
    episodes: str = ""  # episodes per task and evaluation ('20', or '10-20' if mixed)
    interim: bool = False  # some of its results come from unfinished runs
    best: bool = False  # the section's highest success, resolved above the rest (report.best)

    @property
    def compared(self) -> int:
        return len(self.delta.tasks) if self.delta else 0


@dataclass
class Summary:
    rows: list[SummaryRow]
    baseline: str | None
    method: str | None
    caption: str = ""
    notes: tuple[str, ...] = ()
    digits: int = 1
    label: str = "tab:summary"
    checkpoint: str = ""  # canonical rule string, repeated on every CSV row
    study_status: str = ""  # interim | complete | unplanned, repeated on every CSV row

    def sections(self) -> list[tuple[str, list[SummaryRow]]]:
        out: dict[str, list[SummaryRow]] = {}
        for row in self.rows:
            out.setdefault(row.axis, []).append(row)
        return list(out.items())


def axis_sections(
    columns: Sequence[str], axes: Mapping[str, str], baseline: str | None, method: str | None
) -> list[tuple[str, list[str]]]:
    """[(axis, labels)]: baseline and method first in every axis; one 'all' section if the
    study has nothing besides them."""
    heads = [c for c in (baseline, method) if c and c in columns]
    rest = [c for c in columns if c not in heads]
    order = list(dict.fromkeys(axes[c] or "variants" for c in rest))
    if not order:
        head_axes = {axes.get(c) for c in heads}
        name = head_axes.pop() if len(head_axes) == 1 else None
        return [(name or "all", list(columns))]
    return [(a, heads + [c for c in rest if (axes[c] or "variants") == a]) for a in order]


def task_scores(selected: pd.DataFrame, label: str, tasks: Sequence[str]) -> list[np.ndarray]:
    """Per task (in ``tasks`` order) the success fractions of the label's runs (maybe empty)."""
    values = per_seed_values(selected[selected["label"] == label]) if not selected.empty else {}
    return [np.array(list(values.get((label, t), {}).values())) / 100.0 for t in tasks]


def build_summary(
    selected: pd.DataFrame,
    columns: Mapping[str, ColumnInfo],
    categories: Mapping[str, str],
    baseline: str | None,
    method: str | None,
    posterior: Posterior,
    digits: int = 1,
) -> Summary:
    """Rows per axis; every interval, Δ and verdict is read off the one ``posterior``."""
    tasks = list(categories)
    scores = {c: task_scores(selected, c, tasks) for c in columns}
    per_seed = per_seed_values(selected)
    success = {c: group_cell([per_seed.get((c, t)) for t in tasks]) for c in columns}
    base_info = columns.get(baseline) if baseline else None
    rows: list[SummaryRow] = []
    axes = {c: i.axis for c, i in columns.items()}
    by_label = dict(tuple(selected.groupby("label"))) if len(selected) else {}
    n_seeds = selected.groupby("label")["seed"].nunique().to_dict() if len(selected) else {}
    computed: dict[str, SummaryRow] = {}  # baseline and method head every axis: compute once
    for axis, labels in axis_sections(list(columns), axes, baseline, method):
        for label in labels:
            if label in computed:
                rows.append(replace(computed[label], axis=axis))
                continue
            info, frame = columns[label], by_label.get(label)
            role = "baseline" if label == baseline else "method" if label == method else "variant"
            row = SummaryRow(
                axis=axis,
                info=info,
                role=role,
                success=success[label],
                tasks=sum(1 for s in scores[label] if s.size),
                seeds=int(n_seeds.get(label, 0)),
                episodes=_episodes(frame),
                total_tasks=len(tasks),
                mean_ci=posterior.mean(label),
                iqm_ci=posterior.iqm(label),
                interim=frame is not None and bool(frame["interim"].any()),
            )
            if baseline in scores and role != "baseline":
                row.delta = posterior.delta(label, baseline)
                point = _poi_point(scores[label], scores[baseline])
                row.poi = posterior.probability_of_improvement(label, baseline, point)
            if method in scores and role != "method":
                row.delta_method = posterior.delta(label, method)
            if base_info and base_info.params and info.params and role != "baseline":
                row.overhead = info.params - base_info.params
                row.overhead_pct = 100.0 * row.overhead / base_info.params
            computed[label] = row
            rows.append(row)
    rows = _adjust_families(rows)
    return Summary(rows, baseline, method, digits=digits)


def _adjust_families(rows: list[SummaryRow], alpha: float = 0.05) -> list[SummaryRow]:
    """Holm-adjust the overall verdicts within each family: one axis's rows compared with one
    reference (the baseline, or the method). The baseline and the method head every axis, so
    each copy gets the verdict of the family it is read in."""
    verdicts: dict[tuple[int, str], str] = {}
    for axis in dict.fromkeys(r.axis for r in rows):
        members = [i for i, r in enumerate(rows) if r.axis == axis]
        for which in COMPARISONS:
            family = [i for i in members if getattr(rows[i], which) is not None]
            adjusted = holm([getattr(rows[i], which).p_value for i in family])
            for i, p in zip(family, adjusted, strict=True):
                d = getattr(rows[i], which)
                verdicts[(i, which)] = d.verdict if p < alpha else "not resolved"
    return [
        replace(
            row,
            **{
                w: replace(getattr(row, w), verdict=verdicts[(i, w)])
                for w in COMPARISONS
                if getattr(row, w) is not None
            },
        )
        for i, row in enumerate(rows)
    ]


COMPARISONS = ("delta", "delta_method")  # vs the baseline, vs the method


def _episodes(frame: pd.DataFrame | None) -> str:
    if frame is None or frame.empty or frame["imported"].astype(bool).all():
        return ""
    return span(frame["episodes"].astype(int).tolist(), empty="")


def _poi_point(x: list[np.ndarray], y: list[np.ndarray]) -> float:
    """rliable's P(X > Y) on the tasks both have (the interval's point estimate)."""
    shared = [(a, b) for a, b in zip(x, y, strict=True) if a.size and b.size]
    return stats.probability_of_improvement(*zip(*shared, strict=True)) if shared else np.nan
