"""The per-axis summary: overall success, intervals, deltas and cost of every variant.

One section per ablation axis; the baseline and the full method head every section so each
block reads on its own, as the paper's per-axis tables do. Comparisons with the baseline use
only the tasks both have, so an unfinished variant is never credited or blamed for tasks it
has not been evaluated on.
"""

from __future__ import annotations

import csv
import io
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace

import numpy as np
import pandas as pd

from ablate import vocab
from ablate.report import stats
from ablate.report.formatting import (
    fmt_number,
    fmt_params,
    fmt_signed,
    machine_number,
    md_escape,
    span,
    tex_escape,
    tex_table_end,
)
from ablate.report.tables import TEX_PREAMBLE, Cell, group_cell, per_seed_values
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
        replace(row, **{w: replace(getattr(row, w), verdict=verdicts[(i, w)])
                        for w in COMPARISONS if getattr(row, w) is not None})
        for i, row in enumerate(rows)
    ]  # fmt: skip


COMPARISONS = ("delta", "delta_method")  # vs the baseline, vs the method


def _episodes(frame: pd.DataFrame | None) -> str:
    if frame is None or frame.empty or frame["imported"].astype(bool).all():
        return ""
    return span(frame["episodes"].astype(int).tolist(), empty="")


def _poi_point(x: list[np.ndarray], y: list[np.ndarray]) -> float:
    """rliable's P(X > Y) on the tasks both have (the interval's point estimate)."""
    shared = [(a, b) for a, b in zip(x, y, strict=True) if a.size and b.size]
    return stats.probability_of_improvement(*zip(*shared, strict=True)) if shared else np.nan


# ----------------------------------------------------------------------------- rendering


def _pct_ci(ci: stats.Interval, digits: int) -> str:
    if not np.isfinite(ci.point):
        return ""
    return f"[{fmt_number(100 * ci.low, digits)}, {fmt_number(100 * ci.high, digits)}]"


def _success_text(cell: Cell, digits: int) -> str:
    if cell.mean is None:
        return ""
    text = fmt_number(cell.mean, digits)
    return text if cell.std is None else f"{text} ± {fmt_number(cell.std, digits)}"


def _delta_text(delta: DeltaResult | None, digits: int) -> str:
    if delta is None:
        return ""
    mark = "" if delta.paired else " (unpaired)"
    return (
        f"{fmt_signed(100 * delta.interval.point, digits)} {_pct_ci(delta.interval, digits)}{mark}"
    )


def _fields(row: SummaryRow, s: Summary) -> dict[str, str]:
    d = s.digits
    poi, delta = row.poi, row.delta
    published = row.info.imported  # a published number has no episodes to be uncertain about
    mark = ("†" if row.success.partial else "") + ("‡" if row.interim else "")
    return {
        "success": _success_text(row.success, d) + mark,
        "ci": "published" if published else _pct_ci(row.mean_ci, d),
        "iqm": ""
        if not np.isfinite(row.iqm_ci.point)
        else fmt_number(100 * row.iqm_ci.point, d)
        + ("" if published else " " + _pct_ci(row.iqm_ci, d)),
        "delta": _delta_text(delta, d),
        "verdict": "" if delta is None else delta.verdict,
        "tasks": _task_counts(delta),
        "poi": _poi_text(poi),
        "delta_method": _delta_text(row.delta_method, d),
        "verdict_method": "" if row.delta_method is None else row.delta_method.verdict,
        "tasks_method": _task_counts(row.delta_method),
        "params": fmt_params(row.info.params),
        "overhead": ""
        if row.overhead is None
        else (
            f"{'+' if row.overhead >= 0 else '-'}{fmt_params(abs(row.overhead))} "
            f"({fmt_signed(row.overhead_pct, 2)}%)"
        ),
    }


def _task_counts(delta: DeltaResult | None) -> str:
    if delta is None:
        return ""
    return f"{delta.count('better')} / {delta.count('worse')} / {delta.count('not resolved')}"


def uninformative(poi: stats.Interval) -> bool:
    """A P(improve) interval over all of [0, 1]: the design says nothing about it."""
    return poi.low <= 0.0 and poi.high >= 1.0


def _poi_text(poi: stats.Interval | None) -> str:
    if poi is None or not np.isfinite(poi.point):
        return ""
    if uninformative(poi):
        return f"{fmt_number(poi.point, 2)} [0, 1: no information]"
    return f"{fmt_number(poi.point, 2)} [{fmt_number(poi.low, 2)}, {fmt_number(poi.high, 2)}]"


HEADERS = {
    "success": "Success (%)",
    "ci": "95% CI",
    "iqm": "IQM (%) [95% CI]",
    "delta": "Δ vs {b} (pp) [95% CI]",
    "verdict": "Verdict",
    "tasks": "Tasks better / worse / n.r.",
    "poi": "P(improve) [95% CI]",
    "delta_method": "Δ vs {m} (pp) [95% CI]",
    "verdict_method": "Verdict vs {m}",
    "tasks_method": "Tasks better / worse / n.r. vs {m}",
    "params": "Params",
    "overhead": "Overhead",
}


def summary_markdown(s: Summary) -> str:
    heads = [h.format(b=md_escape(s.baseline or "baseline"), m=md_escape(s.method or "method"))
             for h in HEADERS.values()]  # fmt: skip
    lines = [f"**Summary.** {s.caption}"]
    for axis, rows in s.sections():
        lines += ["", f"### {md_escape(axis)}", "", "| Variant | " + " | ".join(heads) + " |"]
        lines.append("|:--|" + "--:|" * len(heads))
        for row in rows:
            f = _fields(row, s)
            if row.best and f["success"]:
                f["success"] = f"**{f['success']}**"
            lines.append(f"| {md_escape(row.info.label)} | " + " | ".join(f.values()) + " |")
    if s.notes:
        lines += ["", *(f"- {n}" for n in s.notes)]
    return "\n".join(lines) + "\n"


CSV_COLUMNS = [
    "axis", "variant", "label", "role", "published", "checkpoint", "episodes", "seeds",
    "interim", "success_mean", "success_std", "tasks", "total_tasks", "mean_ci_low",
    "mean_ci_high", "iqm", "iqm_ci_low", "iqm_ci_high", "delta_vs_baseline", "delta_ci_low",
    "delta_ci_high", "verdict", "tasks_better", "tasks_worse", "tasks_not_resolved",
    "compared_tasks", "delta_paired", "delta_vs_method", "delta_method_ci_low",
    "delta_method_ci_high", "verdict_vs_method", "tasks_better_vs_method", "tasks_worse_vs_method",
    "tasks_not_resolved_vs_method", "prob_improvement", "poi_ci_low", "poi_ci_high", "params",
    "param_overhead", "param_overhead_pct", "ci_method", vocab.STUDY_STATUS_COLUMN,
]  # fmt: skip


def summary_csv(s: Summary) -> str:
    """One row per (axis, variant); rates in percent, P(improve) in [0, 1], '' = not defined."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(CSV_COLUMNS)
    pct = lambda v: machine_number(None if v is None else 100 * v)  # noqa: E731
    for r in s.rows:
        poi, delta = r.poi, r.delta
        dci = delta.interval if delta else None
        pub = r.info.imported
        w.writerow([
            r.axis, r.info.variant, r.info.label, r.role, str(pub).lower(),
            "as published" if pub else s.checkpoint, r.episodes, r.seeds, str(r.interim).lower(),
            machine_number(r.success.mean), machine_number(r.success.std),
            r.tasks, r.total_tasks, pct(None if pub else r.mean_ci.low),
            pct(None if pub else r.mean_ci.high), pct(r.iqm_ci.point),
            pct(None if pub else r.iqm_ci.low), pct(None if pub else r.iqm_ci.high),
            pct(dci.point if dci else None), pct(dci.low if dci else None),
            pct(dci.high if dci else None), delta.verdict if delta else "",
            *((delta.count(v) for v in ("better", "worse", "not resolved")) if delta else ("",) * 3),
            r.compared if delta else "", "" if delta is None else str(delta.paired).lower(),
            *(_csv_delta(r.delta_method, pct)),
            *((r.delta_method.count(v) for v in ("better", "worse", "not resolved"))
              if r.delta_method else ("",) * 3),
            machine_number(poi.point if poi else None), machine_number(poi.low if poi else None),
            machine_number(poi.high if poi else None), r.info.params or "",
            "" if r.overhead is None else r.overhead, machine_number(r.overhead_pct),
            "" if pub else r.mean_ci.method, s.study_status,
        ])  # fmt: skip
    return buf.getvalue()


def _csv_delta(delta: DeltaResult | None, pct) -> tuple[str, str, str, str]:
    if delta is None:
        return ("", "", "", "")
    ci = delta.interval
    return (pct(ci.point), pct(ci.low), pct(ci.high), delta.verdict)


def summary_latex(s: Summary) -> str:
    heads = [tex_escape(h.format(b=s.baseline or "baseline", m=s.method or "method"))
             for h in HEADERS.values()]  # fmt: skip
    width = len(heads) + 1
    out = [TEX_PREAMBLE, "\\begin{table*}[t]", f"\\caption{{{tex_escape(s.caption)}}}"]
    out += [f"\\label{{{s.label}}}", "\\centering", "\\scriptsize", "\\setlength{\\tabcolsep}{3pt}"]
    out += [f"\\begin{{tabular}}{{@{{}}l{'c' * len(heads)}@{{}}}}", "\\toprule"]
    out += ["Variant & " + " & ".join(heads) + " \\\\"]
    for axis, rows in s.sections():
        out += [
            "\\midrule",
            f"\\multicolumn{{{width}}}{{l}}{{\\textit{{{tex_escape(axis)}}}}} \\\\",
        ]
        for row in rows:
            vals = [tex_escape(v) for v in _fields(row, s).values()]
            if row.best and vals[0]:
                vals[0] = f"\\bestcell{{{vals[0]}}}"
            out.append(tex_escape(row.info.label) + " & " + " & ".join(vals) + " \\\\")
    out += tex_table_end(list(s.notes))
    return "\n".join(out) + "\n"
