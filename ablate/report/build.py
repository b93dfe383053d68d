"""`ablate report`: a study's tracked runs -> per-task and summary tables, figures, artifacts.

Writes into ``reports/<study>/`` (or ``--out``)::

    per_task.{md,csv,tex}   one row per task, one column per variant, category/overall averages
    summary.{md,csv,tex}    per axis: success, 95% CIs, IQM, delta and P(improvement) vs the
                            baseline, tasks improved, parameter count and overhead
    ablation.{png,pdf}      with --figure: one panel per axis, a point and 95% CI per variant
    checkpoints.png         with --figure: success vs epoch per variant
    mechanism.{md,csv}      what each part does inside the policy (and .png with --figure)
    paper.{md,csv}          beside the paper's numbers, when reference runs are imported
    conclusions.md          what the study can conclude, one paragraph, for a study with a method

and logs the same files as artifacts (``report/``) of the study's parent run. Every caption
names the checkpoint rule, the seed count and the episode count, and lists missing cells.
"""

from __future__ import annotations

import logging
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from ablate import vocab
from ablate.report.best import ResolvedBest
from ablate.report.captions import interim_notes, missing_lines, write_captions
from ablate.report.categories import resolve_categories
from ablate.report.changes import write_changes
from ablate.report.checkpoints import (
    CheckpointRule,
    candidate_evaluations,
    select_checkpoints,
)
from ablate.report.conclusions import conclusions_text, gate_init_of, write_conclusions
from ablate.report.evidence import best_k, build_evidence
from ablate.report.extras import write_extras
from ablate.report.figures import ablation_figure, checkpoint_figure, save
from ablate.report.formatting import write_formats
from ablate.report.mechanism import (
    MECHANISM_STEM,
    MechanismRow,
    mechanism_rows,
    write_mechanism,
)
from ablate.report.mechanism_figure import mechanism_figure
from ablate.report.model import Evidence, ReportOptions, StudyReport
from ablate.report.paper import (
    PAPER_STEM,
    PaperTable,
    beside_the_study,
    build_paper_table,
    paper_csv,
    paper_markdown,
)
from ablate.report.preflight import check_rule, check_store, parse_formats
from ablate.report.provenance import write_provenance
from ablate.report.seed_variance import without_blocks
from ablate.report.summary import ColumnInfo, build_summary
from ablate.report.summary_tables import summary_csv, summary_latex, summary_markdown
from ablate.report.tables import (
    build_per_task_table,
    per_task_csv,
    per_task_latex,
    per_task_markdown,
)
from ablate.report.tuning import tuning_figures
from ablate.report.uncertainty import (
    Posterior,
    RunEvidence,
    estimate_seed_variance,
    single_run_interval,
)
from ablate.rules import ReportError
from ablate.spec.errors import check_name
from ablate.tracking.export import RECORDS_DIR, default_report_dir, plan_of, spec_text_of
from ablate.tracking.reader import StudyReader
from ablate.tracking.results import UnknownStudyError, label_of, study_tasks, tidy_table
from ablate.tracking.scope import resolve_scope
from ablate.tracking.studies import SpecHints, presented, resolve_study
from ablate.workdir import Workdir

if TYPE_CHECKING:
    from ablate.vocab import PlannedRun

log = logging.getLogger(__name__)

ARTIFACT_DIR = "report"


def _columns(
    records: list[vocab.RunRecord],
    order: Sequence[str],
    base: str | None,
    meth: str | None,
    never_run: Sequence[PlannedRun] = (),
):
    """Column order: the declared variant order, else baseline, method, then first-seen order;
    published columns after all measured ones, in import order. A planned variant with no run
    in the store yet (``never_run``) is an empty column on its planned axis, so an interim
    report shows every variant of its spec, not only those that have started."""
    info: dict[str, list[vocab.RunRecord]] = {}
    for rec in records:
        info.setdefault(label_of(rec.variant, rec.imported), []).append(rec)
    axis_of = {p.variant: p.axis for p in never_run if p.variant not in info}
    rank: dict[str, int] = {}
    for v in (*order, base, meth):
        if v:
            rank.setdefault(v, len(rank))
    measured = [lab for lab, recs in info.items() if not recs[0].imported]
    measured += list(axis_of)
    measured.sort(key=lambda lab: rank.get(lab, len(rank)))
    published = [lab for lab, recs in info.items() if recs[0].imported]
    out = {}
    for lab in measured + published:
        if lab in axis_of:
            out[lab] = ColumnInfo(lab, lab, axis_of[lab], False, None)
            continue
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


def reader_of(source: str | StudyReader) -> StudyReader:
    """A tracking URI (the MLflow store) or a reader as it is (e.g. run records)."""
    if isinstance(source, str):
        from ablate.tracking.mlflow_reader import MlflowReader

        return MlflowReader(source)
    return source


def build_report(
    source: str | StudyReader, study: str, options: ReportOptions, hints: SpecHints | None = None
) -> StudyReport:
    """The report of ``study`` as read from ``source`` (a tracking URI, or a StudyReader)."""
    reader = reader_of(source)
    info = reader.study_info(study)
    scope = resolve_scope(reader, study, info, hints, options.all_configs)
    everything = scope.apply(reader.runs(study))
    beside = beside_the_study(everything)  # other benchmarks' numbers: never in the tables
    records = [r for r in everything if all(r is not b for b in beside)]
    # An explicit spec wins over the parent run's tags: the rule is not part of run identity,
    # so editing it in the spec and re-reporting must take effect.
    info = presented(
        info,
        hints,
        checkpoint_rule=options.checkpoint,
        baseline=options.baseline,
        method=options.method,
    )
    rule = CheckpointRule.parse(info.checkpoint_rule or None)
    tasks = list(dict.fromkeys([*scope.tasks, *study_tasks(records)]))  # planned ones first
    categories = resolve_categories(tasks, info.benchmark, info.reference_categories)
    tidy = tidy_table(records, categories)
    selected = select_checkpoints(tidy, rule)
    order, baseline, method = info.variant_order, info.baseline or None, info.method or None
    columns = _columns(records, order, baseline, method, scope.absent)
    if not records and scope.left_out:
        raise ReportError(
            f"study {study!r} has no runs of this configuration yet "
            f"({scope.caption().removeprefix('Configuration: ').rstrip('.')})"
        )
    if not records:
        raise ReportError(f"study {study!r} has no runs yet (only its parent run)")
    base_label = _resolve_label(baseline, columns) or next(iter(columns))
    method_label = _resolve_label(method, columns)
    candidates = candidate_evaluations(tidy, rule)
    evidence = build_evidence(candidates, reader.episode_outcomes(records))
    mixed = any(r.task == vocab.MIXED for r in records if not r.imported)
    seed_variance = estimate_seed_variance(evidence, best_k(rule), options.seed_sd, mixed=mixed)
    if options.independent_seeds:
        seed_variance = without_blocks(seed_variance)
    posterior = Posterior(
        evidence,
        list(categories),
        best_k(rule),
        seed_variance,
        categories,
        resample_tasks=options.resample_tasks,
        reps=options.reps,
    )
    intervals = _single_run_intervals(evidence, best_k(rule), options.reps)
    table = build_per_task_table(selected, list(columns), categories, options.digits, intervals)
    summary = build_summary(
        selected, columns, categories, base_label, method_label, posterior, options.digits
    )
    status = (
        "unplanned"
        if scope.planned is None or scope.all_configs
        else "interim"
        if scope.unfinished
        else "complete"
    )
    table.study_status = summary.study_status = status
    best = ResolvedBest(posterior)  # bold only what is resolved
    best.mark_table(table)
    best.mark_summary(summary.rows, options.digits)
    summary.checkpoint = str(rule)
    missing = missing_lines(records, selected, columns, list(categories), rule, scope.absent)
    report = StudyReport(
        study,
        info,
        rule,
        tidy,
        selected,
        columns,
        categories,
        table,
        summary,
        posterior,
        missing,
        scope,
        everything,
        beside,
    )
    write_captions(report, base_label, interim_notes(candidates), options.reps)
    return report


def _single_run_intervals(
    evidence: dict[str, dict[str, list[RunEvidence]]], k: int | None, reps: int
) -> dict[tuple[str, str], tuple[float, float]]:
    """(label, task) -> the run's interval in percent, for measured cells of exactly one run."""
    out = {}
    for label, by_task in evidence.items():
        for task, runs in by_task.items():
            if len(runs) == 1 and runs[0].fixed is None:
                ci = single_run_interval(runs[0], k, reps)
                out[(label, task)] = (100 * ci.low, 100 * ci.high)
    return out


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
        note = report.scope.progress() if report.scope is not None else None
        note = note.replace("; every", ";\nevery") if note else None  # two lines under the panels
        paths += save(ablation_figure(s, note), out_dir / "ablation", description=s.caption)
        sections = [(axis, [r.info.label for r in rows]) for axis, rows in s.sections()]
        fig = checkpoint_figure(
            report.tidy, sections, _curve_title(report), s.baseline, s.method, note
        )
        paths += save(fig, out_dir / "checkpoints", ("png",), description=s.caption)
    spec = report.scope.spec if report.scope is not None else None
    return paths + write_changes(spec, report.summary.method, out_dir, options.formats)


def _write_paper(table: PaperTable, out_dir: Path, formats: Sequence[str]) -> list[Path]:
    """paper.md / paper.csv: the study's systems beside the paper's numbers (report/paper.py)."""
    writers = {"md": paper_markdown, "csv": paper_csv}
    return write_formats(out_dir, PAPER_STEM, writers, table, formats)


def _write_conclusions(
    reader: StudyReader,
    report: StudyReport,
    paper: PaperTable | None,
    mechanism: Sequence[MechanismRow],
    out_dir: Path,
) -> list[Path]:
    """conclusions.md (report/conclusions.py); the gate's initial openness from the config of
    one of the method's runs."""
    method = report.summary.method
    run = next((r for r in report.records if r.variant == method and not r.imported), None)
    gate_init = gate_init_of(reader.config(run)) if run is not None else None
    text = conclusions_text(report, paper, mechanism, gate_init)
    return write_conclusions(text, out_dir)


def _curve_title(report: StudyReport) -> str:
    seeds = report.tidy[~report.tidy["imported"].astype(bool)]["seed"].nunique()
    band = "band: ±1 sample std across seeds" if seeds >= 2 else "one seed, no band"
    return f"{report.study}: success vs epoch, mean over tasks and seeds ({band})"


@dataclass
class ReportResult:
    study: str
    out_dir: Path
    paths: list[Path]
    logged_to: str | None
    missing: list[str]


def make_report_in(
    workdir: Workdir, study_or_spec: str | None, out: Path | None, options: ReportOptions
) -> ReportResult:
    """`ablate report` over a work directory: the rule is checked before the store is read,
    and a work directory without a tracking store is a clear error, not an empty report."""
    check_rule(options.checkpoint)
    check_store(workdir)
    return make_report(study_or_spec, workdir.tracking_uri, out, options)


def make_report_from(
    records: Path, study_or_spec: str | None, out: Path | None, options: ReportOptions
) -> ReportResult:
    """`ablate report --from DIR`: the report recomputed from run records, no store at all."""
    from ablate.tracking.bundle.read import BundleReader

    check_rule(options.checkpoint)
    return make_report(study_or_spec, BundleReader.open(records), out, options)


def make_report(
    study_or_spec: str | None,
    source: str | StudyReader,
    out: Path | None = None,
    options: ReportOptions | None = None,
) -> ReportResult:
    """Everything `ablate report` does; raises ReportError / UnknownStudyError on bad input.
    ``source``: a tracking URI (the MLflow store) or a reader (e.g. run records)."""
    options = options or ReportOptions()
    reader = reader_of(source)
    study, hints = resolve_study(study_or_spec, reader)
    try:
        check_name(study, "study")  # it names the output folder: no "..", no "/"
    except ValueError as e:
        raise ReportError(f"{e} (got {study!r})") from None
    report = build_report(reader, study, options, hints)
    out_dir = out or default_report_dir(study)
    paths = write_report(report, out_dir, options)
    paths += write_extras(reader, study, report, out_dir, options.include_extra_evals)
    rows = mechanism_rows(reader, report)  # read once: the mechanism and paper tables share them
    paper = build_paper_table(report, report.beside, rows) if report.beside else None
    if paper is not None:
        paths += _write_paper(paper, out_dir, options.formats)
    if "md" in options.formats:  # a paragraph of markdown, with the tables' md
        paths += _write_conclusions(reader, report, paper, rows, out_dir)
    mechanism = write_mechanism(rows, report, out_dir, options.formats)
    if mechanism and options.figure:
        mechanism.append(mechanism_figure(reader, report, out_dir / f"{MECHANISM_STEM}.png"))
    paths += mechanism
    if options.figure:
        paths += tuning_figures(options.optuna_storage, study, out_dir)
    evidence = write_evidence(reader, report, hints, out_dir / RECORDS_DIR)
    paths.append(write_provenance(reader, report, hints, out_dir, evidence, options))
    logged = reader.attach_report(report.info, paths)
    return ReportResult(study, out_dir, paths, logged, report.missing)


def write_evidence(
    reader: StudyReader, report: StudyReport, hints: SpecHints | None, out: Path
) -> Evidence:
    """The report's run records beside it: every run it stands on (kept or left out as another
    configuration: its captions count them), the plan and the spec. A report made from records
    keeps those records byte for byte."""
    from ablate.tracking.bundle.read import BundleReader
    from ablate.tracking.bundle.write import copy_bundle, write_bundle

    if isinstance(reader, BundleReader):
        copy_bundle(reader.bundle.path, out)
        return Evidence(
            out, reader.bundle.manifest_sha256, len(reader.bundle.runs), reader.bundle.size
        )
    scope = report.scope
    records = [scope.original(r) if scope else r for r in report.records]
    records += list(scope.left_out) if scope else []
    records.sort(key=lambda r: (r.start_time or 0, r.mlflow_run_id or r.run_key))
    plan = plan_of(scope) if scope else None
    spec_text = spec_text_of(reader, scope, hints, report.info) if scope else None
    written = write_bundle(reader, report.info, records, out, plan=plan, spec_text=spec_text)
    return Evidence(out, written.manifest_sha256, written.runs, written.bytes)


__all__ = [
    "ReportError",
    "ReportOptions",
    "ReportResult",
    "StudyReport",
    "UnknownStudyError",
    "build_report",
    "make_report",
    "make_report_from",
    "make_report_in",
    "parse_formats",
    "write_report",
]
