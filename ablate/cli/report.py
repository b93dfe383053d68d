"""Typer commands `ablate report` and `ablate import-results` (registered in ablate/cli/__init__.py).

Thin wrappers: argument parsing only; the work is in ablate.report and ablate.tracking, errors
map to exit codes in ablate.cli.errors (bad input: exit 2, a message on stderr). Imports happen
inside the commands, so registering them costs the command line nothing.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from ablate.cli.errors import fail, user_errors
from ablate.cli.options import (
    AllowExtendsOutsideOption,
    TrackingUriOption,
    WorkdirOption,
    announce_study,
)
from ablate.rules import DEFAULT_SEED_SD
from ablate.vocab import DEFAULT_REFERENCE_AXIS
from ablate.workdir import Workdir


def report(
    study_or_spec: Annotated[
        str | None,
        typer.Argument(help="study name or spec file (.yaml); optional if only one study"),
    ] = None,
    workdir: WorkdirOption = None,
    tracking_uri: TrackingUriOption = None,
    figure: Annotated[
        bool, typer.Option("--figure", help="also draw ablation.{png,pdf} and checkpoints.png")
    ] = False,
    out: Annotated[
        Path | None, typer.Option("--out", help="output folder (default reports/<study>)")
    ] = None,
    format: Annotated[
        str, typer.Option("--format", help="comma-separated table formats: md,csv,tex")
    ] = "md,csv,tex",
    checkpoint: Annotated[
        str | None,
        typer.Option("--checkpoint", help="rule override: last | epoch:N | best_k_mean:K"),
    ] = None,
    digits: Annotated[int, typer.Option("--digits", min=0, max=4, help="decimals shown")] = 1,
    baseline: Annotated[str | None, typer.Option("--baseline", help="baseline variant")] = None,
    method: Annotated[str | None, typer.Option("--method", help="full-method variant")] = None,
    seed_sd: Annotated[
        float,
        typer.Option(
            "--seed-sd",
            min=0,
            max=50,
            help="seed-to-seed SD (pp) assumed where a design has one seed per cell",
        ),
    ] = 100 * DEFAULT_SEED_SD,
    resample_tasks: Annotated[
        bool,
        typer.Option(
            "--resample-tasks",
            help="also resample tasks within categories (claims about the task distribution)",
        ),
    ] = False,
    independent_seeds: Annotated[
        bool,
        typer.Option(
            "--independent-seeds",
            help="treat the variants of one seed as sharing no seed effect (the method before "
            "seeds were blocks; wider Δ intervals, to compare with)",
        ),
    ] = False,
    all_configs: Annotated[
        bool,
        typer.Option(
            "--all-configs",
            help="every configuration of the study (one run per variant, task and seed, "
            "whatever its run key) instead of exactly the spec's planned runs",
        ),
    ] = False,
    include_extra_evals: Annotated[
        bool,
        typer.Option(
            "--include-extra-evals",
            help="also list the `ablate eval` re-evaluations of the study's runs "
            "(extra_evals.md; never pooled into the estimates)",
        ),
    ] = False,
    from_records: Annotated[
        Path | None,
        typer.Option(
            "--from",
            help="recompute from run records (e.g. reports/<study>/records) instead of a "
            "tracking store",
        ),
    ] = None,
    allow_extends_outside: AllowExtendsOutsideOption = False,
) -> None:
    """Tables (md/csv/tex), with --figure the ablation figure, and the run records behind them.

    The report stands on exactly the run keys its spec plans (SPEC, else the spec the study's
    latest `ablate run` recorded, else the plan its records keep); runs of another
    configuration are left out and counted.
    """
    from ablate.report.preflight import check_rule, check_store, parse_formats

    with user_errors():
        wd = None
        check_rule(checkpoint)  # what can be refused at once, before the report code loads
        formats = parse_formats(format)
        if from_records is None:
            wd = Workdir.resolve(workdir, tracking_uri, create=False)  # a report only reads
            check_store(wd)
            from ablate.tracking.studies import check_study_named

            check_study_named(study_or_spec, wd.tracking_uri)  # before the report code loads
            announce_study(study_or_spec, wd)
        from ablate.report.build import ReportOptions, make_report_from, make_report_in
        from ablate.spec.reading import extends_anywhere

        options = ReportOptions(
            formats=formats,
            figure=figure,
            digits=digits,
            checkpoint=checkpoint,
            baseline=baseline,
            method=method,
            seed_sd=seed_sd / 100,
            resample_tasks=resample_tasks,
            independent_seeds=independent_seeds,
            optuna_storage=wd.existing_optuna_storage if wd is not None else None,
            all_configs=all_configs,
            include_extra_evals=include_extra_evals,
        )
        with extends_anywhere(allow_extends_outside):  # for SPEC, loaded deep in the report
            if wd is None:
                assert from_records is not None
                result = make_report_from(from_records, study_or_spec, out, options)
            else:
                result = make_report_in(wd, study_or_spec, out, options)
    for path in result.paths:
        typer.echo(str(path))
    for line in result.missing:
        typer.echo(f"missing: {line}", err=True)
    if result.logged_to:
        typer.echo(f"logged {len(result.paths)} artifacts to parent run {result.logged_to}")


def import_results(
    file: Annotated[Path, typer.Argument(help="wide CSV: category, task, one column per system")],
    study: Annotated[str, typer.Option("--study", help="study to attach the numbers to")],
    workdir: WorkdirOption = None,
    tracking_uri: TrackingUriOption = None,
    axis: Annotated[
        str, typer.Option("--axis", help="axis the published columns are summarised under")
    ] = DEFAULT_REFERENCE_AXIS,
    benchmark: Annotated[
        str | None,
        typer.Option(
            "--benchmark",
            help="the numbers are another benchmark's (e.g. RoboTwin2.0): shown beside the "
            "study's results (paper.md), never among them",
        ),
    ] = None,
    stands_for: Annotated[
        list[str] | None,
        typer.Option(
            "--as", help="COLUMN=VARIANT: the study's variant a column's system is (repeatable)"
        ),
    ] = None,
) -> None:
    """Import published per-task success rates (percent) as reference runs of a study."""
    from ablate.spec.errors import check_name
    from ablate.tracking.reference import import_reference, read_reference_csv

    try:
        check_name(study, "study")
        check_name(axis, "axis")
    except ValueError as e:
        raise fail(f"--study/--axis: {e} (got {study!r}, {axis!r})") from None
    mapping: dict[str, str] = {}
    for pair in stands_for or []:
        column, sep, variant = pair.partition("=")
        if not sep or not column or not variant:
            raise fail(f"--as: expected COLUMN=VARIANT (got {pair!r})")
        mapping[column] = variant
    if mapping and not benchmark:
        raise fail("--as maps another benchmark's systems to variants: give --benchmark too")
    if benchmark is not None:
        benchmark = " ".join(benchmark.split())  # " X" and "X" are one benchmark
        if not benchmark or len(benchmark) > 128 or any(c in benchmark for c in "|\n"):
            raise fail(
                f"--benchmark: a name of 1 to 128 characters without '|' (got {benchmark!r})"
            )
    with user_errors():
        read_reference_csv(file)  # every check before anything is written
        wd = Workdir.resolve(workdir, tracking_uri)
        # Same artifact layout as the tracker's experiments, should the import create the study.
        location = None if wd.tracking_uri_override else (wd.artifact_root / study).as_uri()
        run_ids = import_reference(
            wd.tracking_uri,
            study,
            file,
            axis=axis,
            artifact_location=location,
            benchmark=benchmark,
            stands_for=mapping,
        )
    typer.echo(f"imported {len(run_ids)} reference run(s) into study {study!r}")
