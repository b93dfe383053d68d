"""The paper-style comparison: every system of the study beside the paper's numbers for it.

The study's own numbers (success with its 95% interval, Δ vs the method with its
family-adjusted verdict, parameters, training minutes, ``predict_action`` latency) come from the
report's summary and runs. The paper's come from reference runs imported with a benchmark
(``ablate import-results FILE --benchmark NAME --as COLUMN=VARIANT``): one column per benchmark,
each system's unweighted mean over that table's tasks. Those were measured on other tasks,
robots and budgets, so they stand beside the study's numbers and never enter a Δ; what can be
compared is the ordering, and the caption gives the rank correlation over the systems both
have (with how many: over a handful of systems it says little).
"""

from __future__ import annotations

import csv
import io
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from scipy.stats import spearmanr

from ablate import vocab
from ablate.report.formatting import fmt_number, fmt_params, md_escape
from ablate.report.mechanism import MechanismRow
from ablate.report.model import StudyReport
from ablate.report.summary import SummaryRow
from ablate.report.summary_tables import delta_text, pct_ci

PAPER_STEM = "paper"
TRAIN_S = f"{vocab.METRIC_PHASE_PREFIX}train_s"
LATENCY_MS = f"{vocab.METRIC_MECHANISM_PREFIX}latency_ms"


def beside_the_study(records: Sequence[vocab.RunRecord]) -> list[vocab.RunRecord]:
    """Published runs of another benchmark: shown beside the study, never among its runs."""
    return [r for r in records if r.imported and r.tags.get(vocab.TAG_REFERENCE_BENCHMARK)]


@dataclass
class PaperRow:
    system: str
    row: SummaryRow | None  # the study's summary row (None: a system only the paper has)
    train_min: float | None = None
    latency_ms: float | None = None
    paper: dict[str, float] = field(default_factory=dict)  # benchmark -> mean success (%)


@dataclass
class PaperTable:
    benchmarks: list[str]
    rows: list[PaperRow]
    method: str | None
    caption: str = ""
    digits: int = 1
    checkpoint: str = ""  # canonical rule string, repeated on every CSV row
    axes: list[tuple[str, list[str]]] = field(default_factory=list)  # the summary's sections


def _mean(values: Sequence[float]) -> float | None:
    return float(np.mean(values)) if values else None


def _paper_mean(record: vocab.RunRecord) -> float:
    """A published system's unweighted mean over its table's tasks (percent)."""
    return round(100.0 * float(np.mean([e.success for e in record.evals])), 9)  # no float dust


def build_paper_table(
    report: StudyReport, beside: Sequence[vocab.RunRecord], mechanism: Sequence[MechanismRow]
) -> PaperTable:
    """``mechanism``: the mechanism table's rows, whose training seconds and predict_action
    latency (at each run's chosen checkpoint) the table repeats in minutes and milliseconds."""
    rows_by_label = {}
    for _, rows in report.summary.sections():
        for row in rows:
            if not row.info.imported:
                rows_by_label.setdefault(row.info.label, row)
    measured = {m.label: m.values for m in mechanism}
    table_rows: dict[str, PaperRow] = {}
    for label, row in rows_by_label.items():
        values = measured.get(label, {})
        train = [v / 60.0 for v in values.get(TRAIN_S, [])]
        table_rows[row.info.variant] = PaperRow(
            label, row, _mean(train), _mean(values.get(LATENCY_MS, []))
        )
    benchmarks: list[str] = []
    unmatched: list[str] = []  # --as targets the study has no variant of
    for rec in beside:
        bench = rec.tags[vocab.TAG_REFERENCE_BENCHMARK]
        if bench not in benchmarks:
            benchmarks.append(bench)
        of = rec.tags.get(vocab.TAG_REFERENCE_OF)
        system = rec.tags.get(vocab.TAG_REFERENCE_SYSTEM, rec.variant)
        if of and of not in table_rows:
            unmatched.append(f"{system} ({bench}) -> {of}")
        key = of if of in table_rows else f"paper:{system}"
        target = table_rows.setdefault(key, PaperRow(system, None))
        target.paper[bench] = _paper_mean(rec)
    table = PaperTable(benchmarks, list(table_rows.values()), report.summary.method)
    table.digits = report.summary.digits
    table.checkpoint = report.summary.checkpoint
    table.axes = [(axis, [r.info.label for r in rows]) for axis, rows in report.summary.sections()]
    table.caption = _caption(report, table, beside)
    if unmatched:
        table.caption += (
            f" Mapped to variants this study does not have, so shown as the paper's own rows: "
            f"{', '.join(unmatched)}."
        )
    return table


def _among(table: PaperTable, labels: Sequence[str] | None) -> list[PaperRow]:
    """The rows an agreement counts: of ``labels`` (all if None), never one whose numbers come
    from unfinished runs (an interim value would move the ordering as the runs finish)."""
    return [
        r
        for r in table.rows
        if (labels is None or (r.row is not None and r.row.info.label in labels))
        and not (r.row is not None and r.row.interim)
    ]


def rank_agreement(
    table: PaperTable, bench: str, labels: Sequence[str] | None = None
) -> tuple[float | None, int]:
    """Spearman's rank correlation of the study's success and the paper's on ``bench`` over
    the variants (of ``labels``: one axis) that have both, and how many that is."""
    pairs = [
        (r.row.success.mean, r.paper[bench])
        for r in _among(table, labels)
        if r.row is not None and r.row.success.mean is not None and bench in r.paper
    ]
    if len(pairs) < 3:
        return None, len(pairs)
    rho = spearmanr([p[0] for p in pairs], [p[1] for p in pairs]).statistic
    return (None if not np.isfinite(rho) else float(rho)), len(pairs)


def sign_agreement(
    table: PaperTable, bench: str, labels: Sequence[str] | None = None
) -> tuple[int, int]:
    """Of the variants (of ``labels``) with a Δ vs the method here and a paper number on
    ``bench`` (the method's too), how many differ from the method in the paper's direction:
    (agree, of)."""
    method = next((r for r in table.rows if r.row is not None and r.row.role == "method"), None)
    if method is None or method.row is None or method.row.interim or bench not in method.paper:
        return 0, 0  # no method, or an unfinished one, to differ from
    agree = total = 0
    for r in _among(table, labels):
        delta = r.row.delta_method if r.row is not None else None
        if delta is None or bench not in r.paper or r is method:
            continue
        here = np.sign(delta.interval.point)
        paper = np.sign(r.paper[bench] - method.paper[bench])
        total += 1
        agree += int(here == paper)
    return agree, total


def _caption(report: StudyReport, table: PaperTable, beside: Sequence[vocab.RunRecord]) -> str:
    seeds = len({r.seed for r in report.records if not r.imported})
    episodes = next(
        (r.row.episodes for r in table.rows if r.row is not None and r.row.episodes), ""
    )
    sources = sorted({r.tags.get(vocab.TAG_SOURCE, "?") for r in beside})
    agreement = []
    for bench in table.benchmarks:
        rho, n = rank_agreement(table, bench)
        text = (
            f"{bench}: rank correlation {fmt_number(rho, 2)} over {n} variants"
            if rho is not None
            else f"{bench}: {n} shared variant(s), too few to rank"
        )
        agree, of = sign_agreement(table, bench)
        if of:
            text += f", Δ vs {table.method} of the paper's sign for {agree} of {of}"
        agreement.append(text)
    method = table.method or "the method"
    return (
        f"Each variant of study {report.study} beside the paper's number for it (checkpoint: "
        f"{report.summary.checkpoint}; seeds: {seeds}; episodes per task and evaluation: "
        f"{episodes}). Here: overall success with its 95% interval and Δ vs {method} with its "
        f"family-adjusted verdict, as in the summary; training minutes and predict_action "
        f"latency (one observation, median of the mechanism probe's calls) at each run's chosen "
        f"checkpoint, averaged over the variant's runs (as in mechanism.md). Paper: each system's unweighted mean over the tasks of the paper's "
        f"table for that benchmark ({', '.join(sources)}); measured on other tasks, robots and "
        f"budgets, so it is never a Δ against the numbers here, only an ordering to compare "
        f"({'; '.join(agreement)}; ‡: from unfinished runs, left out of every agreement)."
    )


HEADERS = [
    "Variant", "Params", "Success here (%)", "95% CI", "Δ vs {m} (pp) [95% CI]", "Verdict",
    "Train (min)", "predict_action (ms)",
]  # fmt: skip


def _cells(r: PaperRow, t: PaperTable) -> list[str]:
    d = t.digits
    row = r.row
    interim = "‡" if row is not None and row.interim else ""
    here = ["", "", "", "", "", ""]
    if row is not None:
        delta = row.delta_method
        here = [
            fmt_params(row.info.params),
            "" if row.success.mean is None else fmt_number(row.success.mean, d) + interim,
            pct_ci(row.mean_ci, d),
            delta_text(delta, d),
            "" if delta is None else delta.verdict,
            "" if r.train_min is None else fmt_number(r.train_min, 1),
        ]
    latency = "" if r.latency_ms is None else fmt_number(r.latency_ms, 1)
    paper = [fmt_number(r.paper[b], d) if b in r.paper else "" for b in t.benchmarks]
    return [md_escape(r.system), *here, latency, *paper]


def paper_markdown(t: PaperTable) -> str:
    heads = [h.format(m=t.method or "method") for h in HEADERS]
    heads += [f"{md_escape(b)} (paper, %)" for b in t.benchmarks]
    lines = [f"**Beside the paper.** {t.caption}", "", "| " + " | ".join(heads) + " |"]
    lines.append("|:--|" + "--:|" * (len(heads) - 1))
    lines += ["| " + " | ".join(_cells(r, t)) + " |" for r in t.rows]
    if len(t.axes) > 1:
        lines += ["", *_agreement_lines(t)]
    return "\n".join(lines) + "\n"


def _agreement_lines(t: PaperTable) -> list[str]:
    """Per axis and benchmark: how the axis's variants order here and in the paper."""
    method = t.method or "method"
    lines = [
        f"**Agreement with the paper, per axis** (the method and baseline are in every axis; "
        f"Spearman's rank correlation of success over the axis's variants with both numbers; "
        f"Δ vs {method} of the paper's sign: how many variants differ from {method} here in "
        f"the direction they do in the paper, resolved or not).",
        "",
        f"| Axis | Benchmark | Variants | Rank correlation | Δ vs {method} of the paper's sign |",
        "|:--|:--|--:|--:|--:|",
    ]
    for a in axis_agreements(t):
        shown = fmt_number(a.rho, 2) if a.rho is not None else "too few"
        lines.append(
            f"| {md_escape(a.axis)} | {md_escape(a.benchmark)} | {a.ranked} | {shown} | "
            f"{a.agree} of {a.signed} |"
        )
    return lines


@dataclass(frozen=True)
class AxisAgreement:
    axis: str
    benchmark: str
    rho: float | None  # Spearman over ``ranked`` variants; None below 3
    ranked: int
    agree: int  # of ``signed`` Δ vs the method, how many have the paper's sign
    signed: int


def axis_agreements(t: PaperTable) -> list[AxisAgreement]:
    """Per axis and benchmark with anything to compare: rank and sign agreement."""
    out = []
    for axis, labels in t.axes:
        for bench in t.benchmarks:
            rho, n = rank_agreement(t, bench, labels)
            agree, of = sign_agreement(t, bench, labels)
            if n or of:
                out.append(AxisAgreement(axis, bench, rho, n, agree, of))
    return out


CSV_COLUMNS = [
    "system", "params", "success_pct", "ci_low_pct", "ci_high_pct", "delta_method_pp",
    "delta_method_low_pp", "delta_method_high_pp", "verdict_method", "train_min", "predict_ms",
]  # fmt: skip


def _csv_here(r: PaperRow) -> list[object]:
    """The study's numbers of a row (blank for a system only the paper has)."""
    row = r.row
    latency = "" if r.latency_ms is None else r.latency_ms
    if row is None:
        return [""] * 9 + [latency]
    ci, delta = row.mean_ci, row.delta_method
    compared: list[object] = ["", "", "", ""]
    if delta is not None:
        d = delta.interval
        compared = [100 * d.point, 100 * d.low, 100 * d.high, delta.verdict]
    return [
        row.info.params or "",
        "" if row.success.mean is None else row.success.mean,
        100 * ci.low if np.isfinite(ci.low) else "",
        100 * ci.high if np.isfinite(ci.high) else "",
        *compared,
        "" if r.train_min is None else r.train_min,
        latency,
    ]


def paper_csv(t: PaperTable) -> str:
    """Full precision, one row per system; blank where a number does not exist."""
    out = io.StringIO()
    w = csv.writer(out)
    w.writerow([*CSV_COLUMNS, *[f"paper_{b}_pct" for b in t.benchmarks], "checkpoint"])
    for r in t.rows:
        w.writerow(
            [r.system, *_csv_here(r), *[r.paper.get(b, "") for b in t.benchmarks], t.checkpoint]
        )
    return out.getvalue()
