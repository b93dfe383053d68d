"""`ablate plan`: the runs a spec expands to, and with --design its power and cost.

Thin: ablate.plan builds the plan, ablate.report.design the design's numbers.
"""

from __future__ import annotations

import json
from typing import TYPE_CHECKING, Annotated

import typer

from ablate.cli.errors import err, user_errors
from ablate.cli.options import (
    AllowExtendsOutsideOption,
    JsonOpt,
    SetOption,
    SpecOrStudyArg,
    TrackingUriOption,
    WorkdirOpt,
    load_study_spec,
)
from ablate.workdir import Workdir

if TYPE_CHECKING:
    from ablate.spec.models import StudySpec


def plan(
    spec: SpecOrStudyArg,
    workdir: WorkdirOpt = None,
    tracking_uri: TrackingUriOption = None,
    set_: SetOption = None,
    allow_extends_outside: AllowExtendsOutsideOption = False,
    json_: JsonOpt = False,
    design: Annotated[
        bool,
        typer.Option(
            "--design", help="the design's power: Δ half-width, minimum detectable effect"
        ),
    ] = False,
    effect: Annotated[
        float | None,
        typer.Option(
            "--effect",
            min=0,
            max=100,
            help="with --design: warn unless Δ of this many pp is resolvable, and print the "
            "smallest designs (seeds, episodes) that resolve it, with their cost",
        ),
    ] = None,
    nodes: Annotated[
        int | None,
        typer.Option(
            "--nodes",
            min=1,
            max=10_000,
            help="with --design: also estimate the wall time on N Ray nodes like this machine",
        ),
    ] = None,
    seed_correlation: Annotated[
        float | None,
        typer.Option(
            "--seed-correlation",
            min=0.0,
            max=0.99,
            help="with --design: the correlation of two variants' seed effects at one seed "
            "(seeds as blocks; default: measured by earlier studies in the work directory)",
        ),
    ] = None,
) -> None:
    """List the runs a spec expands to (before anything trains), with their status."""
    from ablate.execution.progress import print_rows
    from ablate.execution.scheduler import PLAN_COLUMNS, plan_rows
    from ablate.plan.runs import plan as make_plan

    with user_errors():
        study = load_study_spec(spec, workdir, tracking_uri, set_, allow_extends_outside)
        if design:
            wd = Workdir.resolve(workdir, tracking_uri, create=False)  # planning only reads
            _print_design(study, wd, effect, nodes, json_, seed_correlation)
            return
        rows = plan_rows(
            study, make_plan(study), Workdir.resolve(workdir, tracking_uri, create=False)
        )
    if json_:
        typer.echo(json.dumps(rows, indent=2))
    else:
        print_rows(rows, PLAN_COLUMNS, title=f"study {study.name}: {len(rows)} runs")


def _print_design(
    study: StudySpec,
    wd: Workdir,
    effect: float | None,
    nodes: int | None,
    json_: bool,
    seed_correlation: float | None = None,
) -> None:
    from ablate.report.design import design_and_cost

    report, cost = design_and_cost(
        study, wd, effect, nodes, note=err.print, seed_corr=seed_correlation
    )
    if json_:
        typer.echo(json.dumps(report.to_json() | cost.to_json(), indent=2))
    else:
        for line in [*report.lines(), *cost.lines()]:
            (err.print if line.startswith("warning") else typer.echo)(line)
