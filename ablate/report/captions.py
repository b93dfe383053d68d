"""What a report says about itself: missing cells, interim runs, and every caption.

Captions name the checkpoint rule, the seed and episode counts, the interval method and the
verdict rule, so a table separated from its report still says how its numbers were made.
"""

from __future__ import annotations

import re
from collections import Counter
from collections.abc import Sequence
from typing import TYPE_CHECKING

import pandas as pd

from ablate import vocab
from ablate.report.best import RULE as BOLD_RULE
from ablate.report.checkpoints import CheckpointRule
from ablate.report.formatting import span
from ablate.report.stats import median_half_width
from ablate.tracking.results import label_of

if TYPE_CHECKING:
    from ablate.report.model import StudyReport
    from ablate.vocab import PlannedRun


def _span(values: Sequence[int]) -> str:
    return span(values, empty="n/a")


def _statuses(records, label: str, tasks) -> str:
    counts = Counter(
        r.status
        for r in records
        if label_of(r.variant, r.imported) == label and (r.task == vocab.MIXED or r.task in tasks)
    )
    return ", ".join(f"{n} {s}" for s, n in sorted(counts.items())) or "no runs"


def missing_lines(
    records, selected, columns, tasks, rule: CheckpointRule, never_run: Sequence[PlannedRun] = ()
) -> list[str]:
    """One line per column with missing cells or seeds, with the statuses of the runs behind;
    then one per variant with planned runs the store has no run of at all (``never_run``, from
    ablate.report.scope), which no column can show: a variant never started has none."""
    seeds = selected.groupby(["label", "task"])["seed"].nunique().to_dict() if len(selected) else {}
    extra = "" if rule.needs_finished_run else f"; a cell needs an evaluation at epoch {rule.value}"
    lines = []
    never_started = {run.variant for run in never_run}
    for lab, col in columns.items():
        absent = [t for t in tasks if (lab, t) not in seeds]
        if (
            col.params is None
            and lab in never_started
            and not any(label_of(r.variant, r.imported) == lab for r in records)
        ):
            continue  # a variant with no run at all: its not-started line below says it
        if absent and col.imported:
            lines.append(f"{lab}: not reported for {len(absent)} task(s): {', '.join(absent)}")
        elif absent:
            which = "all tasks" if len(absent) == len(tasks) else ", ".join(absent)
            why = _statuses(records, lab, absent)
            lines.append(
                f"{lab}: missing {len(absent)} of {len(tasks)} ({which}); runs: {why}{extra}"
            )
        most = max((n for (c, _), n in seeds.items() if c == lab), default=0)
        short = [t for t in tasks if 0 < seeds.get((lab, t), most) < most]
        for t in short:
            why = _statuses(records, lab, [t])
            lines.append(f"{lab} × {t}: {seeds[(lab, t)]} of {most} seeds; runs: {why}{extra}")
    never: dict[str, list[str]] = {}
    for run in never_run:
        never.setdefault(run.variant, []).append(run.describe())
    for variant, runs in never.items():
        text = f"{len(runs)} planned run(s) not started: {', '.join(runs)}"
        at = next((i for i, line in enumerate(lines) if line.startswith(f"{variant}: ")), None)
        if at is None:
            lines.append(f"{variant}: {text}")
        else:  # one line per variant: what is missing and what has not started
            lines[at] += f"; {text}"
    return lines


def interim_notes(candidates: pd.DataFrame) -> list[str]:
    """One line per unfinished run standing in for a result: its status and latest epoch."""
    if candidates.empty or not candidates["interim"].any():
        return []
    rows = candidates[candidates["interim"]]
    latest = rows.groupby(["label", "seed", "status", "run_id"], sort=False)["epoch"].max()
    return [
        f"{label} seed {seed}: {status} run, latest evaluation at epoch {int(epoch)}"
        for (label, seed, status, _), epoch in latest.items()
    ]


def _selection_note(rule: CheckpointRule) -> str:
    if rule.kind != "best_k_mean":
        return ""
    return (
        f" The best-{rule.value} selection is re-applied in every replicate and its optimism "
        f"(winner's curse, bootstrap estimate) is removed from the intervals' centre; the "
        f"printed value is the rule's raw value."
    )


def family_sizes(summary) -> list[int]:
    """How many comparisons each family holds: the rows of one axis compared with one reference
    (the baseline, or the method), as the Holm adjustment counts them."""
    sizes = []
    for _, rows in summary.sections():
        for which in ("delta", "delta_method"):
            n = sum(1 for r in rows if getattr(r, which) is not None)
            if n:
                sizes.append(n)
    return sizes


def _families_text(sizes: list[int]) -> str:
    if not sizes:
        return "no comparisons"
    low, high = min(sizes), max(sizes)
    count = f"{low}" if low == high else f"{low} to {high}"
    return f"{count} comparison{'' if high == 1 else 's'} per family"


def _comparison_note(report: StudyReport, base_label: str) -> str:
    """What Δ is against, how verdicts are adjusted, and which comparisons are unpaired."""
    summary, post = report.summary, report.posterior
    method = summary.method
    has_method = bool(method and method != base_label)
    refs = f"against {base_label} (the baseline)" + (
        f" and against {method} (the study's method: does changing a part hurt the full model?)"
        if has_method
        else ""
    )
    per_task = f"against {base_label}" + (f" and against {method}" if has_method else "")
    text = (
        f"Δ (pp) is {refs}, on the tasks both have, paired on the shared evaluation states. "
        f"A verdict is better/worse when Δ is resolved after Holm adjustment across its family "
        f"(the rows of one axis compared with one reference; "
        f"{_families_text(family_sizes(summary))}), else not resolved; the intervals shown are "
        f"per comparison. P(improve) is against {base_label}; an interval that spans all of "
        f"[0, 1] is marked 'no information'. The per-task counts are {per_task}; per-task "
        f"verdicts are Holm-adjusted over the tasks compared."
    )
    unpaired = sorted(post.unpaired & set(report.columns))
    if unpaired:
        text += (
            f" Unpaired (no per-episode records, so drawn independently and marked "
            f"'unpaired'): {', '.join(unpaired)}."
        )
    return text


def conclusion_note(summary) -> str:
    """What the design can and cannot conclude, from its own intervals: the comparisons an
    ablation asks (vs the method; vs the baseline when there is no other variant)."""
    rows = [r for _, section in summary.sections() for r in section]
    which = "delta_method" if any(r.role == "variant" for r in rows) and summary.method else "delta"
    reference = summary.method if which == "delta_method" else summary.baseline
    deltas = {r.info.label: getattr(r, which) for r in rows if getattr(r, which) is not None}
    if not deltas:
        return ""
    resolved = sorted(f"{k} {d.verdict}" for k, d in deltas.items() if d.verdict != "not resolved")
    open_ = [d.interval for d in deltas.values() if d.verdict == "not resolved"]
    parts = []
    if resolved:
        parts.append(f"resolved against {reference}: {', '.join(resolved)}")
    if open_:
        harm = -100 * min(ci.low for ci in open_)
        gain = 100 * max(ci.high for ci in open_)
        half = 100 * median_half_width(open_)
        n = len(open_)
        one = n == 1
        parts.append(
            f"the {'' if one else f'{n} '}unresolved comparison{'' if one else 's'} with "
            f"{reference} rule{'s' if one else ''} out harms larger than about {harm:.0f} pp and "
            f"gains larger than about {gain:.0f} pp, and say{'s' if one else ''} nothing of "
            f"smaller differences (a Δ here is resolved only beyond about ±{half:.0f} pp, the "
            f"median 95% half-width)"
        )
    return "What this design can conclude: " + "; ".join(parts) + "."


def numerics_note(records: Sequence[vocab.RunRecord]) -> str:
    """A caption sentence when the compared runs were trained by code of different numerics
    (their ``numerics_digest`` tags differ): a Δ between such runs spans a code change."""
    by_variant: dict[str, set[str]] = {}
    for rec in records:
        if rec.imported:
            continue
        digest = rec.tags.get(vocab.TAG_ENV_PREFIX + "numerics_digest", "unrecorded")
        by_variant.setdefault(rec.variant, set()).add(digest)
    digests = sorted({d for ds in by_variant.values() for d in ds})
    if len(digests) < 2:
        return ""
    groups = []
    for digest in digests:
        names = [v for v, ds in by_variant.items() if ds == {digest}]
        if names:
            groups.append(f"{', '.join(names)} at numerics digest {digest}")
    mixed = [v for v, ds in by_variant.items() if len(ds) > 1]
    if mixed:
        groups.append(f"{', '.join(mixed)} with runs at several")
    return (
        f"Code: the runs compared here were trained by code of {len(digests)} numerics digests "
        f"({'; '.join(groups)}): a Δ between variants of different digests spans a code change "
        f"as well as the variant."
    )


def write_captions(report: StudyReport, base_label: str, interim: list[str], reps: int) -> None:
    study, rule, selected = report.study, report.rule, report.selected
    table, summary, columns = report.per_task, report.summary, report.columns
    measured = selected[~selected["imported"].astype(bool)] if len(selected) else selected
    seeds = measured.groupby("label")["seed"].nunique().tolist() if len(measured) else []
    episodes = measured["episodes"].astype(int).tolist() if len(measured) else []
    published = [c for c, i in columns.items() if i.imported]
    protocol = (
        f"{rule.describe()}; seeds: {_span(seeds)}; "
        f"episodes per task and evaluation: {_span(episodes)}"
        if len(measured)
        else "published numbers only: checkpoint rule, seeds and episodes as in their source"
    )
    if interim:
        protocol += f"; includes interim results of {len(interim)} unfinished run(s), marked ‡"
    tail = (
        " Columns marked (published) are imported numbers, taken as their source reports them."
        if published
        else ""
    )
    code = numerics_note(report.records)
    if code:
        tail += f" {code}"
    if report.scope is not None:  # which configuration, and what of the study was left out
        tail += f" {report.scope.caption()}"
    table.caption = (
        f"Per-task success rate (%) of study {study} ({protocol}). Mean ± sample std across "
        f"seeds where a cell has several; where one run stands behind a cell, [low, high] is "
        f"that run's 95% interval over its evaluation episodes (Jeffreys"
        f"{'; the best-of-K selection re-applied' if rule.kind == 'best_k_mean' else ''}). "
        f"Category and overall averages are unweighted over tasks. {BOLD_RULE}{tail}"
    )
    summary.caption = (
        f"Overall success (%) per variant of study {study} by ablation axis ({protocol}). "
        f"95% intervals: {report.posterior.method}; {reps} replicates, percentile, widened "
        f"where needed to contain the estimate.{_selection_note(rule)} IQM = interquartile "
        f"mean over runs × tasks. {_comparison_note(report, base_label)} {BOLD_RULE} "
        f"{conclusion_note(summary)}{tail}"
    )
    notes = [f"Incomplete — {m}" for m in report.missing]
    notes += [f"‡ Interim — {line}" for line in interim]
    if any(c.partial for r in table.rows for c in r.cells.values()):
        notes.append("† rests on fewer seeds or tasks than the rest of its column.")
    table.notes = notes
    summary.notes = tuple(notes)
    slug = re.sub(r"[^A-Za-z0-9]+", "_", study)
    table.label, summary.label = f"tab:{slug}_per_task", f"tab:{slug}_summary"
