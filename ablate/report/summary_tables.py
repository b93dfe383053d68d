"""The per-axis summary written out: Markdown, CSV and LaTeX of a :class:`Summary`.

Every table names its checkpoint rule, seed count and episode count (in its caption, from
:mod:`ablate.report.captions`); the CSV keeps full precision, the Markdown and LaTeX round to
the study's digits and never print a bold value the intervals do not support
(:mod:`ablate.report.best`).
"""

from __future__ import annotations

import csv
import io

import numpy as np

from ablate import vocab
from ablate.report import stats
from ablate.report.formatting import (
    fmt_number,
    fmt_params,
    fmt_signed,
    machine_number,
    md_escape,
    tex_escape,
    tex_table_end,
)
from ablate.report.summary import Summary, SummaryRow
from ablate.report.tables import TEX_PREAMBLE, Cell
from ablate.report.uncertainty import DeltaResult


def pct_ci(ci: stats.Interval, digits: int) -> str:
    if not np.isfinite(ci.point):
        return ""
    return f"[{fmt_number(100 * ci.low, digits)}, {fmt_number(100 * ci.high, digits)}]"


def _success_text(cell: Cell, digits: int) -> str:
    if cell.mean is None:
        return ""
    text = fmt_number(cell.mean, digits)
    return text if cell.std is None else f"{text} ± {fmt_number(cell.std, digits)}"


def delta_text(delta: DeltaResult | None, digits: int) -> str:
    if delta is None:
        return ""
    mark = "" if delta.paired else " (unpaired)"
    return (
        f"{fmt_signed(100 * delta.interval.point, digits)} {pct_ci(delta.interval, digits)}{mark}"
    )


def _fields(row: SummaryRow, s: Summary) -> dict[str, str]:
    d = s.digits
    poi, delta = row.poi, row.delta
    published = row.info.imported  # a published number has no episodes to be uncertain about
    mark = ("†" if row.success.partial else "") + ("‡" if row.interim else "")
    return {
        "success": _success_text(row.success, d) + mark,
        "ci": "published" if published else pct_ci(row.mean_ci, d),
        "iqm": ""
        if not np.isfinite(row.iqm_ci.point)
        else fmt_number(100 * row.iqm_ci.point, d)
        + ("" if published else " " + pct_ci(row.iqm_ci, d)),
        "delta": delta_text(delta, d),
        "verdict": "" if delta is None else delta.verdict,
        "tasks": _task_counts(delta),
        "poi": _poi_text(poi),
        "delta_method": delta_text(row.delta_method, d),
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
    heads = [
        h.format(b=md_escape(s.baseline or "baseline"), m=md_escape(s.method or "method"))
        for h in HEADERS.values()
    ]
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
    "axis",
    "variant",
    "label",
    "role",
    "published",
    "checkpoint",
    "episodes",
    "seeds",
    "interim",
    "success_mean",
    "success_std",
    "tasks",
    "total_tasks",
    "mean_ci_low",
    "mean_ci_high",
    "iqm",
    "iqm_ci_low",
    "iqm_ci_high",
    "delta_vs_baseline",
    "delta_ci_low",
    "delta_ci_high",
    "verdict",
    "tasks_better",
    "tasks_worse",
    "tasks_not_resolved",
    "compared_tasks",
    "delta_paired",
    "delta_vs_method",
    "delta_method_ci_low",
    "delta_method_ci_high",
    "verdict_vs_method",
    "tasks_better_vs_method",
    "tasks_worse_vs_method",
    "tasks_not_resolved_vs_method",
    "prob_improvement",
    "poi_ci_low",
    "poi_ci_high",
    "params",
    "param_overhead",
    "param_overhead_pct",
    "ci_method",
    vocab.STUDY_STATUS_COLUMN,
]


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
        w.writerow(
            [
                r.axis,
                r.info.variant,
                r.info.label,
                r.role,
                str(pub).lower(),
                "as published" if pub else s.checkpoint,
                r.episodes,
                r.seeds,
                str(r.interim).lower(),
                machine_number(r.success.mean),
                machine_number(r.success.std),
                r.tasks,
                r.total_tasks,
                pct(None if pub else r.mean_ci.low),
                pct(None if pub else r.mean_ci.high),
                pct(r.iqm_ci.point),
                pct(None if pub else r.iqm_ci.low),
                pct(None if pub else r.iqm_ci.high),
                pct(dci.point if dci else None),
                pct(dci.low if dci else None),
                pct(dci.high if dci else None),
                delta.verdict if delta else "",
                *(
                    (delta.count(v) for v in ("better", "worse", "not resolved"))
                    if delta
                    else ("",) * 3
                ),
                r.compared if delta else "",
                "" if delta is None else str(delta.paired).lower(),
                *(_csv_delta(r.delta_method, pct)),
                *(
                    (r.delta_method.count(v) for v in ("better", "worse", "not resolved"))
                    if r.delta_method
                    else ("",) * 3
                ),
                machine_number(poi.point if poi else None),
                machine_number(poi.low if poi else None),
                machine_number(poi.high if poi else None),
                r.info.params or "",
                "" if r.overhead is None else r.overhead,
                machine_number(r.overhead_pct),
                "" if pub else r.mean_ci.method,
                s.study_status,
            ]
        )
    return buf.getvalue()


def _csv_delta(delta: DeltaResult | None, pct) -> tuple[str, str, str, str]:
    if delta is None:
        return ("", "", "", "")
    ci = delta.interval
    return (pct(ci.point), pct(ci.low), pct(ci.high), delta.verdict)


def summary_latex(s: Summary) -> str:
    heads = [
        tex_escape(h.format(b=s.baseline or "baseline", m=s.method or "method"))
        for h in HEADERS.values()
    ]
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
