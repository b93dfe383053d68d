"""`ablate report`: a study's tracked runs -> per-task and summary tables, figures, artifacts.

Writes into ``reports/<study>/`` (or ``--out``)::

    per_task.{md,csv,tex}   one row per task, one column per variant, category/overall averages
    summary.{md,csv,tex}    per axis: success, 95% CIs, IQM, delta and P(improvement) vs the
                            baseline, tasks improved, parameter count and overhead
    ablation.{png,pdf}      with --figure: one panel per axis, a point and 95% CI per variant
    checkpoints.png         with --figure: success vs epoch per variant

and logs the same files as artifacts (``report/``) of the study's parent run. Every caption
names the checkpoint rule, the seed count and the episode count, and lists missing cells.
"""

from __future__ import annotations

import logging
import re
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import pandas as pd
import yaml
from mlflow.tracking import MlflowClient

from ablate import records as R
from ablate.categories import resolve_categories
from ablate.checkpoints import CheckpointRule, select_checkpoints
from ablate.report_figures import ablation_figure, checkpoint_figure, save
from ablate.report_summary import (
    ColumnInfo,
    Summary,
    build_summary,
    summary_csv,
    summary_latex,
    summary_markdown,
)
from ablate.report_tables import (
    PerTaskTable,
    build_per_task_table,
    per_task_csv,
    per_task_latex,
    per_task_markdown,
)
from ablate.report_tuning import tuning_figures
from ablate.results import (
    StudyInfo,
    UnknownStudyError,
    label_of,
    list_studies,
    load_study_info,
    load_study_runs,
    study_tasks,
    tidy_table,
)
from ablate.spec_io import check_name

log = logging.getLogger(__name__)

FORMATS = ("md", "csv", "tex")
ARTIFACT_DIR = "report"


class ReportError(Exception):
    """A report that cannot be made; the message says why and what exists instead."""


@dataclass
class ReportOptions:
    formats: tuple[str, ...] = FORMATS
    figure: bool = False
    digits: int = 1
    checkpoint: str | None = None  # overrides the study's rule
    baseline: str | None = None  # overrides the parent run's tag
    method: str | None = None
    reps: int = 2000
    optuna_storage: str | None = None  # with figure: add the tuning figures of a tuned study


@dataclass
class StudyReport:
    study: str
    info: StudyInfo
    rule: CheckpointRule
    tidy: pd.DataFrame
    selected: pd.DataFrame
    columns: dict[str, ColumnInfo]
    categories: dict[str, str]
    per_task: PerTaskTable
    summary: Summary
    missing: list[str] = field(default_factory=list)


def parse_formats(text: str | Sequence[str]) -> tuple[str, ...]:
    items = [f.strip().lower() for f in (text.split(",") if isinstance(text, str) else text)]
    bad = [f for f in items if f not in FORMATS]
    if bad or not items:
        raise ReportError(f"unknown format(s) {bad}; choose from {','.join(FORMATS)}")
    return tuple(dict.fromkeys(items))


@dataclass(frozen=True)
class SpecHints:
    """What a spec file says about presentation, when the tracker has not recorded it."""

    name: str
    checkpoint: str | None = None
    baseline: str | None = None
    method: str | None = None
    variants: tuple[str, ...] = ()


def read_spec_hints(path: Path) -> SpecHints:
    """The study name (from ``name:``) and, if ablate.spec can load it, rule and variant order."""
    try:
        raw = yaml.safe_load(path.read_text()) or {}
    except (OSError, UnicodeDecodeError, yaml.YAMLError) as e:
        raise ReportError(f"{path}: cannot read spec: {e}") from None
    name = raw.get("name") if isinstance(raw, dict) else None
    from ablate.spec import SpecError, load_spec

    try:
        spec = load_spec(path)
    except SpecError as e:
        if not name:
            raise ReportError(f"{path}: spec has no 'name:' field") from None
        # The study's runs still carry their settings; say that the spec's are not used.
        problems = "; ".join(str(i) for i in e.issues[:3])
        log.warning(
            "warning: %s does not load (%s); reporting study %r with the checkpoint rule and "
            "variant order recorded in the tracking store instead",
            path,
            problems,
            name,
        )
        return SpecHints(str(name))
    return SpecHints(
        name or spec.name,
        spec.eval.checkpoint,
        spec.baseline,
        spec.method,
        tuple(v.name for v in spec.variants),
    )


def resolve_study(study_or_spec: str | None, tracking_uri: str) -> tuple[str, SpecHints | None]:
    """A study name, a spec path, or nothing (only valid when the store holds one study)."""
    if study_or_spec and (
        study_or_spec.endswith((".yaml", ".yml")) or Path(study_or_spec).is_file()
    ):
        hints = read_spec_hints(Path(study_or_spec))
        return hints.name, hints
    if study_or_spec:
        return study_or_spec, None
    studies = list_studies(tracking_uri)
    if len(studies) == 1:
        return studies[0], None
    found = ", ".join(studies) if studies else "none"
    raise ReportError(f"name a study or spec; studies in this tracking store: {found}")


def _columns(records: list[R.RunRecord], order: Sequence[str], base: str | None, meth: str | None):
    """Column order: the declared variant order, else baseline, method, then first-seen order;
    published columns after all measured ones, in import order."""
    info: dict[str, list[R.RunRecord]] = {}
    for rec in records:
        info.setdefault(label_of(rec.variant, rec.imported), []).append(rec)
    rank: dict[str, int] = {}
    for v in (*order, base, meth):
        if v:
            rank.setdefault(v, len(rank))
    measured = [lab for lab, recs in info.items() if not recs[0].imported]
    measured.sort(key=lambda lab: rank.get(lab, len(rank)))
    published = [lab for lab, recs in info.items() if recs[0].imported]
    out = {}
    for lab in measured + published:
        recs = info[lab]
        params = Counter(r.params for r in recs if r.params).most_common(1)
        axis = Counter(r.axis for r in recs).most_common(1)[0][0]
        pc = params[0][0] if params else None
        out[lab] = ColumnInfo(lab, recs[0].variant, axis, recs[0].imported, pc)
    return out


def _resolve_label(name: str | None, columns: dict[str, ColumnInfo]) -> str | None:
    if name is None:
        return None
    if name in columns:
        return name
    published = label_of(name, True)
    return published if published in columns else None


def _span(values: Sequence[int]) -> str:
    values = sorted(set(values))
    if not values:
        return "n/a"
    return str(values[0]) if len(values) == 1 else f"{values[0]}–{values[-1]}"


def _statuses(records, label: str, tasks) -> str:
    counts = Counter(
        r.status for r in records if label_of(r.variant, r.imported) == label
        and (r.task == R.MIXED or r.task in tasks)
    )  # fmt: skip
    return ", ".join(f"{n} {s}" for s, n in sorted(counts.items())) or "no runs"


def _missing(records, selected, columns, tasks, rule: CheckpointRule) -> list[str]:
    """One line per column with missing cells or seeds, with the statuses of the runs behind."""
    seeds = selected.groupby(["label", "task"])["seed"].nunique().to_dict() if len(selected) else {}
    extra = "" if rule.needs_finished_run else f"; a cell needs an evaluation at epoch {rule.value}"
    lines = []
    for lab, col in columns.items():
        absent = [t for t in tasks if (lab, t) not in seeds]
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
    return lines


def build_report(
    tracking_uri: str, study: str, options: ReportOptions, hints: SpecHints | None = None
) -> StudyReport:
    info = load_study_info(tracking_uri, study)
    records = load_study_runs(tracking_uri, study)
    # An explicit spec wins over the parent run's tags: the rule is not part of run identity,
    # so editing it in the spec and re-reporting must take effect.
    rule = CheckpointRule.parse(
        options.checkpoint or (hints and hints.checkpoint) or info.checkpoint_rule or None
    )
    tasks = study_tasks(records)
    categories = resolve_categories(tasks, info.benchmark, info.reference_categories)
    tidy = tidy_table(records, categories)
    selected = select_checkpoints(tidy, rule)
    order = (hints.variants if hints else ()) or info.variant_order
    baseline = options.baseline or (hints and hints.baseline) or info.baseline or None
    method = options.method or (hints and hints.method) or info.method or None
    columns = _columns(records, order, baseline, method)
    if not columns:
        raise ReportError(f"study {study!r} has no runs yet (only its parent run)")
    base_label = _resolve_label(baseline, columns) or next(iter(columns))
    method_label = _resolve_label(method, columns)
    table = build_per_task_table(selected, list(columns), categories, options.digits)
    summary = build_summary(
        selected, columns, categories, base_label, method_label, options.digits, options.reps
    )
    summary.checkpoint = str(rule)
    missing = _missing(records, selected, columns, list(categories), rule)
    _captions(study, rule, selected, columns, table, summary, missing, base_label, options.reps)
    return StudyReport(
        study, info, rule, tidy, selected, columns, categories, table, summary, missing
    )


def _captions(study, rule, selected, columns, table, summary, missing, base_label, reps):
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
    pub = (
        " Columns marked (published) are imported numbers, taken as their source reports them."
        if published
        else ""
    )
    table.caption = (
        f"Per-task success rate (%) of study {study} ({protocol}). Mean ± sample std across "
        f"seeds where a cell has several. Category and overall averages are unweighted over "
        f"tasks. Best value per row in bold.{pub}"
    )
    ci = "; ".join(dict.fromkeys(r.mean_ci.method for r in summary.rows))
    summary.caption = (
        f"Overall success (%) per variant of study {study} by ablation axis ({protocol}). "
        f"95% CIs: {ci} (percentile, {reps} resamples); IQM = interquartile mean over runs × "
        f"tasks; Δ, tasks improved and P(improve) are against {base_label} on the tasks both "
        f"have.{pub}"
    )
    notes = [f"Incomplete — {m}" for m in missing]
    if any(c.partial for r in table.rows for c in r.cells.values()):
        notes.append("† rests on fewer seeds or tasks than the rest of its column.")
    table.notes = notes
    summary.notes = tuple(notes)
    slug = re.sub(r"[^A-Za-z0-9]+", "_", study)
    table.label, summary.label = f"tab:{slug}_per_task", f"tab:{slug}_summary"


def write_report(report: StudyReport, out_dir: Path, options: ReportOptions) -> list[Path]:
    out_dir.mkdir(parents=True, exist_ok=True)
    writers = {
        "md": (per_task_markdown, summary_markdown),
        "csv": (per_task_csv, summary_csv),
        "tex": (per_task_latex, summary_latex),
    }
    paths = []
    for fmt in options.formats:
        per_task, summary = writers[fmt]
        for stem, text in (
            ("per_task", per_task(report.per_task)),
            ("summary", summary(report.summary)),
        ):
            path = out_dir / f"{stem}.{fmt}"
            path.write_text(text, encoding="utf-8")
            paths.append(path)
    if options.figure:
        s = report.summary
        paths += save(ablation_figure(s), out_dir / "ablation", description=s.caption)
        sections = [(axis, [r.info.label for r in rows]) for axis, rows in s.sections()]
        fig = checkpoint_figure(report.tidy, sections, _curve_title(report), s.baseline, s.method)
        paths += save(fig, out_dir / "checkpoints", ("png",), description=s.caption)
    return paths


def _curve_title(report: StudyReport) -> str:
    seeds = report.tidy[~report.tidy["imported"].astype(bool)]["seed"].nunique()
    band = "band: ±1 sample std across seeds" if seeds >= 2 else "one seed, no band"
    return f"{report.study}: success vs epoch, mean over tasks and seeds ({band})"


def log_artifacts(tracking_uri: str, run_id: str | None, paths: Sequence[Path]) -> bool:
    """Attach the report files to the study's parent run; False when there is none."""
    if run_id is None:
        return False
    client = MlflowClient(tracking_uri)
    for path in paths:
        client.log_artifact(run_id, str(path), artifact_path=ARTIFACT_DIR)
    return True


@dataclass
class ReportResult:
    study: str
    out_dir: Path
    paths: list[Path]
    logged_to: str | None
    missing: list[str]


def make_report(
    study_or_spec: str | None,
    tracking_uri: str,
    out: Path | None = None,
    options: ReportOptions | None = None,
) -> ReportResult:
    """Everything `ablate report` does; raises ReportError / UnknownStudyError on bad input."""
    options = options or ReportOptions()
    study, hints = resolve_study(study_or_spec, tracking_uri)
    try:
        check_name(study, "study")  # it names the output folder: no "..", no "/"
    except ValueError as e:
        raise ReportError(f"{e} (got {study!r})") from None
    report = build_report(tracking_uri, study, options, hints)
    out_dir = out or Path("reports") / re.sub(r"[^\w.-]+", "_", study)
    paths = write_report(report, out_dir, options)
    if options.figure:
        paths += tuning_figures(options.optuna_storage, study, out_dir)
    logged = log_artifacts(tracking_uri, report.info.parent_run_id, paths)
    return ReportResult(
        study, out_dir, paths, report.info.parent_run_id if logged else None, report.missing
    )


__all__ = [
    "ReportError",
    "ReportOptions",
    "ReportResult",
    "StudyReport",
    "UnknownStudyError",
    "build_report",
    "make_report",
    "parse_formats",
    "write_report",
]
