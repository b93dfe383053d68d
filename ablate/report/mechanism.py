"""mechanism.{md,csv} and mechanism.png: what each part does inside the policy, per variant.

The values are the mechanism probe's (ablate.execution.mechanism), logged as ``mech/*`` beside
every evaluation: read at each run's chosen checkpoint (the report's rule), averaged over the
run's seeds with a 95% t interval over seeds (none from one seed), beside the run's training
and evaluation seconds. The panel draws the same values against the epoch. A run trained before
the probe existed has no ``mech/*`` values: its cells say so, and the caption counts them.
"""

from __future__ import annotations

import math
import statistics
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from ablate import vocab
from ablate.report.formatting import write_formats

if TYPE_CHECKING:
    from ablate.report.model import StudyReport
    from ablate.tracking.reader import StudyReader

MECHANISM_STEM = "mechanism"
_PREFIX = vocab.METRIC_MECHANISM_PREFIX

# (metric, column title, digits): the table's columns, in order.
COLUMNS: tuple[tuple[str, str, int], ...] = (
    (_PREFIX + "gate", "gate openness", 3),
    (_PREFIX + "film_rel", "modulation ‖Δx‖/‖x‖", 3),
    (_PREFIX + "trend_effect", "trend effect on denoiser", 3),
    (_PREFIX + "future_mse", "future MSE (head)", 4),
    (_PREFIX + "future_probe_r2", "future R² (ridge on z_t)", 3),
    (_PREFIX + "latency_ms", "predict_action ms", 1),
    (vocab.METRIC_PHASE_PREFIX + "train_s", "train s", 0),
    (vocab.METRIC_PHASE_PREFIX + "eval_s", "eval s", 0),
)
CURVES = (_PREFIX + "gate", _PREFIX + "trend_effect", _PREFIX + "future_probe_r2")


@dataclass
class MechanismRow:
    label: str
    axis: str
    seeds: int  # runs read (one per seed)
    probed: int  # of those, runs with mechanism values
    values: dict[str, list[float]]  # metric -> one value per run that has it


def _t95(df: int) -> float:
    """The two-sided 95% quantile of Student's t with ``df`` degrees of freedom."""
    from scipy.stats import t

    return float(t.ppf(0.975, df))


def t_interval(values: Sequence[float]) -> tuple[float, float, float] | None:
    """(mean, low, high): the 95% t interval over seeds; low = high = mean from one seed."""
    if not values:
        return None
    mean = statistics.fmean(values)
    if len(values) == 1:
        return mean, mean, mean
    half = _t95(len(values) - 1) * statistics.stdev(values) / math.sqrt(len(values))
    return mean, mean - half, mean + half


def cell(values: list[float], digits: int) -> str:
    """mean [lo, hi] over seeds (t interval), the value alone from one seed, '-' from none."""
    ci = t_interval(values)
    if ci is None:
        return "-"
    mean, low, high = ci
    if len(values) == 1:
        return f"{mean:.{digits}f}"
    return f"{mean:.{digits}f} [{low:.{digits}f}, {high:.{digits}f}]"


def mechanism_rows(reader: StudyReader, report: StudyReport) -> list[MechanismRow]:
    """One row per measured variant (the report's column order), values at chosen checkpoints."""
    chosen = _chosen_epochs(report)
    by_label: dict[str, list[vocab.RunRecord]] = {}
    for rec in report.records:
        if not rec.imported and (rec.mlflow_run_id or rec.run_key) in chosen:
            by_label.setdefault(rec.variant, []).append(rec)
    rows = []
    for label, info in report.columns.items():
        recs = by_label.get(info.variant, [])
        if info.imported or not recs:
            continue
        values: dict[str, list[float]] = {name: [] for name, _, _ in COLUMNS}
        probed = 0
        for rec in recs:
            epoch = chosen.get(rec.mlflow_run_id or rec.run_key)
            at = _values_at(reader, rec, epoch)
            probed += any(k.startswith(_PREFIX) for k in at)
            for name in values:
                if name in at:
                    values[name].append(at[name])
                elif name in rec.metrics and not name.startswith(_PREFIX):
                    values[name].append(rec.metrics[name])  # seconds: one per run
        rows.append(MechanismRow(label, info.axis, len(recs), probed, values))
    return rows


def _chosen_epochs(report: StudyReport) -> dict[str, int]:
    """run id -> the epoch the report's rule chose for it (the latest over its tasks); a rule
    that averages several evaluations (best_k_mean) chooses no one epoch: the run's latest."""
    latest = report.tidy.groupby("run_id")["epoch"].max()
    out: dict[str, int] = {}
    for run_id, epoch in zip(report.selected["run_id"], report.selected["epoch"], strict=True):
        key = str(run_id)
        chosen = int(latest[run_id]) if math.isnan(float(epoch)) else int(epoch)
        out[key] = max(chosen, out.get(key, 0))
    return out


def _values_at(reader: StudyReader, rec: vocab.RunRecord, epoch: int | None) -> dict[str, float]:
    """The run's mech/* values logged at ``epoch`` (its chosen checkpoint)."""
    if epoch is None:
        return {}
    return {
        p.key: p.value
        for p in reader.metric_history(rec)
        if p.key.startswith(_PREFIX) and p.step == epoch
    }


def mechanism_markdown(rows: Sequence[MechanismRow], caption: str) -> str:
    head = ["Variant", "Axis", "Seeds"] + [title for _, title, _ in COLUMNS]
    lines = [f"**Table.** {caption}", "", "| " + " | ".join(head) + " |"]
    lines.append("|:--|:--|--:|" + "--:|" * len(COLUMNS))
    for r in rows:
        seeds = f"{r.seeds}" if r.probed == r.seeds else f"{r.seeds} ({r.probed} probed)"
        cells = [cell(r.values[name], digits) for name, _, digits in COLUMNS]
        lines.append("| " + " | ".join([r.label, r.axis, seeds, *cells]) + " |")
    return "\n".join(lines) + "\n"


def mechanism_csv(rows: Sequence[MechanismRow]) -> str:
    """Long form: one line per variant and metric, mean and the values it averages."""
    out = ["variant,axis,metric,runs,mean,values"]
    for r in rows:
        for name, _, _ in COLUMNS:
            vals = r.values[name]
            mean = f"{statistics.fmean(vals):.6g}" if vals else ""
            listed = ";".join(f"{v:.6g}" for v in vals)
            out.append(f"{r.label},{r.axis},{name},{len(vals)},{mean},{listed}")
    return "\n".join(out) + "\n"


def caption_of(report: StudyReport, rows: Sequence[MechanismRow]) -> str:
    unprobed = sum(r.seeds - r.probed for r in rows)
    seeds = sorted({r.seeds for r in rows})
    text = (
        f"What each part does inside the policy, at each run's chosen checkpoint "
        f"(checkpoint rule: {report.rule}); mean over {'/'.join(map(str, seeds))} seed(s) with "
        "a 95% t interval over seeds (none from one seed). Probe: 128 demonstration windows "
        "per run, the same rows for every variant of a seed (ablate.execution.mechanism). "
        "Gate openness: sigmoid of the gated FiLM's gate, mean over sites (at initialisation "
        "the sigmoid of its initial bias: 0.119 at the default -2). Modulation: ‖y − x‖/‖x‖ at the injection sites. Trend effect: "
        "relative change of the denoiser's output when each window's u_t is swapped for "
        "another's. Future R²: a ridge probe from z_t to the future targets, held-out half."
    )
    if report.rule.kind == "best_k_mean":
        text += (
            " The rule averages several evaluations, so no one checkpoint is chosen: these are "
            "the values at each run's latest evaluation."
        )
    if unprobed:
        text += f" {unprobed} run(s) trained before the probe existed carry no values ('-')."
    return text


def write_mechanism(
    rows: Sequence[MechanismRow], report: StudyReport, out_dir: Path, formats: Sequence[str]
) -> list[Path]:
    """mechanism.md / .csv when some run has mech/ values (the panel: mechanism_figure)."""
    if not any(r.probed for r in rows):
        return []
    writers = {
        "md": lambda rs: mechanism_markdown(rs, caption_of(report, rs)),
        "csv": mechanism_csv,
    }
    return write_formats(out_dir, MECHANISM_STEM, writers, rows, formats)
