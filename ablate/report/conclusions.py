"""conclusions.md: what a study can conclude, in one paragraph computed from its report.

An ablation is read against its method: each variant's Δ vs the method (seeds as blocks,
paired on the shared evaluation states; its 95% interval per comparison, its verdict
Holm-adjusted within the axis). The paragraph says which Δ are resolved, which variants the
design cannot tell apart from the method and what each interval rules out (a harm larger than
its lower end, a gain larger than its upper end), whether the method's trend pathway was
active (its gate against its initial openness, the trend effect on the denoiser: the
mechanism table's values), and how the study's orderings agree with the paper's (report/paper.py),
with the caveat its resolution puts on them. The README and docs/results.md quote it verbatim
(tests/ablate/report/test_published.py), so a claim about a study is always its report's.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path

from ablate import vocab
from ablate.report.formatting import fmt_number, fmt_signed
from ablate.report.mechanism import MechanismRow, cell, t_interval
from ablate.report.model import StudyReport
from ablate.report.paper import PaperTable, axis_agreements
from ablate.report.provenance import status_sentence
from ablate.report.stats import Interval, median_half_width
from ablate.report.summary import SummaryRow

CONCLUSIONS_FILE = "conclusions.md"
TITLE = "**What this study concludes.**"
GATE = vocab.METRIC_MECHANISM_PREFIX + "gate"
TREND_EFFECT = vocab.METRIC_MECHANISM_PREFIX + "trend_effect"


def _pp(x: float, digits: int) -> str:
    return fmt_signed(100 * x, digits)


def _ci(row: SummaryRow) -> Interval:
    assert row.delta_method is not None  # _compared keeps only rows that have one
    return row.delta_method.interval


def _resolved(row: SummaryRow) -> bool:
    return row.delta_method is not None and row.delta_method.verdict != "not resolved"


def _delta(row: SummaryRow, digits: int) -> str:
    ci = _ci(row)
    return (
        f"{row.info.label} {_pp(ci.point, digits)} [{_pp(ci.low, digits)}, {_pp(ci.high, digits)}]"
    )


def _compared(report: StudyReport) -> list[SummaryRow]:
    """Every row with a Δ vs the method, once (the baseline heads every axis)."""
    seen: dict[str, SummaryRow] = {}
    for _, rows in report.summary.sections():
        for row in rows:
            if row.delta_method is not None and not row.info.imported:
                seen.setdefault(row.info.label, row)
    return list(seen.values())


def _comparisons(rows: Sequence[SummaryRow], method: str, digits: int) -> list[str]:
    """The Δ sentences: resolved ones, the rest, and what their intervals rule out."""
    resolved = [r for r in rows if _resolved(r)]
    open_ = [r for r in rows if not _resolved(r)]
    out = []
    if resolved:
        listed = ", ".join(
            f"{_delta(r, digits)} ({r.delta_method.verdict if r.delta_method else ''})"
            for r in resolved
        )
        out.append(f"Resolved against {method}: {listed} (Δ vs {method}, pp).")
    else:
        out.append(f"No variant is resolved from {method}.")
    if not open_:
        return out
    half = 100 * median_half_width([_ci(r) for r in open_])
    groups: dict[str, list[str]] = {}
    for r in open_:
        axis = "the baseline" if r.role == "baseline" else r.axis
        groups.setdefault(axis, []).append(_delta(r, digits))
    listed = "; ".join(f"{axis}: {', '.join(items)}" for axis, items in groups.items())
    out.append(
        f"It cannot tell apart from {method} (not resolved after Holm adjustment; a Δ is "
        f"resolved here only beyond about ±{fmt_number(half, 0)} pp, the median 95% "
        f"half-width): {listed} (Δ vs {method}, pp)."
    )
    harms = sorted((r for r in open_ if _ci(r).low < 0), key=lambda r: -_ci(r).low)
    if harms:
        least, most = harms[0], harms[-1]
        bound = f"{fmt_number(-100 * _ci(least).low, digits)} pp for {least.info.label}"
        if most is not least:
            bound = f"from {bound} to {fmt_number(-100 * _ci(most).low, digits)} pp for {most.info.label}"
        out.append(
            f"So for each of them it rules out a harm larger than its interval's lower end "
            f"({bound}) and a gain larger than its upper end, and says nothing of smaller "
            f"differences."
        )
    return out


def _mechanism(method: str, rows: Sequence[MechanismRow], gate_init: float | None) -> str:
    """Whether the method's trend pathway was active, in plain words, with its numbers: its
    gate above its initial openness and the trend effect above 0 (the lower ends of their t
    intervals over seeds; the values themselves from one seed)."""
    row = next((r for r in rows if r.label == method), None)
    gates, effects = (
        (row.values.get(GATE, []), row.values.get(TREND_EFFECT, [])) if row else ([], [])
    )
    gate, effect = t_interval(gates), t_interval(effects)
    if gate is None or effect is None:
        return ""
    opened = gate_init is None or gate[1] > gate_init
    state = "was active" if opened and effect[1] > 0 else "was not shown to be active"
    init = "" if gate_init is None else f" from {gate_init:.3f} at initialisation"
    over = "95% t intervals over seeds" if len(gates) > 1 else "one seed, so no interval"
    return (
        f"The trend pathway of {method} {state} at this scale: its gate opened to "
        f"{cell(gates, 3)}{init}, and swapping each window's u_t for another's changes the "
        f"denoiser's output by {cell(effects, 3)} of its size (mechanism.md; {over})."
    )


def _agreement(table: PaperTable | None, method: str, resolved: int, compared: int) -> str:
    if table is None or not table.benchmarks:
        return ""
    parts = []
    for a in axis_agreements(table):
        ranked = (
            f"rank correlation {fmt_number(a.rho, 2)} over {a.ranked} variants"
            if a.rho is not None
            else f"{a.ranked} variant(s), too few to rank"
        )
        signs = f", sign {a.agree} of {a.signed}" if a.signed else ""
        parts.append(f"{a.axis} on {a.benchmark}: {ranked}{signs}")
    if not parts:
        return ""
    caveat = (
        "no Δ here is resolved, so each of these signs and ranks is within the design's noise "
        "and says little either way"
        if resolved == 0
        else f"only {resolved} of {compared} Δ here are resolved; the other signs and ranks are "
        f"within the design's noise"
    )
    return (
        f"Against the paper's numbers (paper.md; other benchmarks, so orderings only): "
        f"{'; '.join(parts)} (sign: variants that differ from {method} in the paper's "
        f"direction); {caveat}."
    )


def conclusions_text(
    report: StudyReport,
    paper: PaperTable | None,
    mechanism: Sequence[MechanismRow],
    gate_init: float | None,
) -> str:
    """The paragraph, or "" for a study without a method and variants compared with it."""
    method = report.summary.method
    rows = _compared(report)
    if not method or not rows:
        return ""
    measured = report.selected[~report.selected["imported"].astype(bool)]
    seeds = measured["seed"].nunique()
    episodes = next((r.episodes for r in rows if r.episodes), "")
    head = (
        f"{TITLE} Study {report.study} ({status_sentence(report)}; checkpoint: "
        f"{report.summary.checkpoint}; {seeds} seed{'s' if seeds != 1 else ''}; {episodes} "
        f"episodes per task and evaluation; the summary's Δ vs {method} with its 95% "
        f"interval per comparison, verdicts Holm-adjusted within each axis)."
    )
    resolved = sum(1 for r in rows if _resolved(r))
    sentences = [
        head,
        *_comparisons(rows, method, report.summary.digits),
        _mechanism(method, mechanism, gate_init),
        _agreement(paper, method, resolved, len(rows)),
    ]
    return " ".join(s for s in sentences if s)


def gate_init_of(config: dict | None) -> float | None:
    """The gate's openness at initialisation, sigmoid(gate_bias), from a run's config."""
    trend = ((config or {}).get("policy") or {}).get("trend") or {}
    bias = trend.get("gate_bias")
    return None if bias is None else 1.0 / (1.0 + math.exp(-float(bias)))


def write_conclusions(text: str, out_dir: Path) -> list[Path]:
    if not text:
        return []
    path = out_dir / CONCLUSIONS_FILE
    path.write_text(text + "\n", encoding="utf-8")
    return [path]
