"""The ``ablate`` command line. Thin wrappers only: parse arguments, call, map errors to exits.

Exit codes (one mapping, :mod:`ablate.cli.errors`): 0 success, 1 some run failed, 2 a user
mistake (bad spec, busy study), 130 Ctrl-C. Everything heavy (torch, Ray, MLflow, simulators) is
imported inside the command that needs it, so `ablate --help` imports none of it.
"""

from __future__ import annotations

import json
import logging
import os
import sys
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import typer

from ablate.cli.diff import diff
from ablate.cli.errors import err, user_errors
from ablate.cli.eval_command import eval_command
from ablate.cli.gc_command import gc
from ablate.cli.options import (
    AllowExtendsOutsideOption,
    SetOption,
    SpecOrStudyArg,
    TrackingUriOption,
    load_study_spec,
)
from ablate.cli.records import export, import_records
from ablate.cli.report import import_results, report
from ablate.cli.schema_command import schema
from ablate.cli.status import status
from ablate.redact import redact
from ablate.workdir import Workdir

if TYPE_CHECKING:
    from ablate.spec.models import StudySpec

# MLflow announces schema migrations at INFO on first use of a store; keep the output ours.
logging.getLogger("mlflow").setLevel(logging.WARNING)

app = typer.Typer(
    no_args_is_help=True,
    add_completion=False,
    help="Declarative, resumable ablation studies for point-cloud diffusion policies.",
)
app.command("report")(report)
app.command("import-results")(import_results)
app.command("export")(export)
app.command("import")(import_records)
app.command("gc")(gc)
app.command("status")(status)
app.command("eval")(eval_command)
app.command("diff")(diff)
app.command("schema")(schema)

SpecArg = SpecOrStudyArg  # a spec file, or a study's name (ablate.tracking.named)
WorkdirOpt = Annotated[
    Path | None, typer.Option("--workdir", help="work directory (default ./.ablate)")
]
JsonOpt = Annotated[bool, typer.Option("--json", help="print JSON instead of a table")]
AddressOpt = Annotated[
    str | None, typer.Option("--address", help="Ray cluster address (default: $RAY_ADDRESS)")
]
MaxParallelOpt = Annotated[
    int | None, typer.Option("--max-parallel", min=1, help="at most N runs at once")
]
ProgressOpt = Annotated[bool, typer.Option(help="live progress lines")]
StorageOpt = Annotated[
    str | None,
    typer.Option(
        "--storage",
        help="where workers keep checkpoints and journals: a path or s3://bucket/dir "
        "(default: $ABLATE_STORAGE, else the work directory)",
    ),
]


@app.command()
def plan(
    spec: SpecArg,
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
    study: StudySpec, wd: Workdir, effect: float | None, nodes: int | None, json_: bool,
    seed_correlation: float | None = None,
) -> None:  # fmt: skip
    from ablate.report.design import design_and_cost

    report, cost = design_and_cost(
        study, wd, effect, nodes, note=err.print, seed_corr=seed_correlation
    )
    if json_:
        typer.echo(json.dumps(report.to_json() | cost.to_json(), indent=2))
    else:
        for line in [*report.lines(), *cost.lines()]:
            (err.print if line.startswith("warning") else typer.echo)(line)


@app.command()
def run(
    spec: SpecArg,
    workdir: WorkdirOpt = None,
    tracking_uri: TrackingUriOption = None,
    set_: SetOption = None,
    allow_extends_outside: AllowExtendsOutsideOption = False,
    address: AddressOpt = None,
    max_parallel: MaxParallelOpt = None,
    retries: Annotated[
        int,
        typer.Option("--retries", min=0, max=100, help="relaunches of a failed run (each resumes)"),
    ] = 0,
    progress: ProgressOpt = True,
    storage: StorageOpt = None,
) -> None:
    """Train and evaluate every pending run; finished run keys are skipped (cached)."""
    from ablate.execution.progress import StudyProgress
    from ablate.execution.scheduler import run_study
    from ablate.plan.runs import plan as make_plan

    with user_errors(resume_hint="run `ablate run` again to resume"):
        study = load_study_spec(spec, workdir, tracking_uri, set_, allow_extends_outside)
        runs = make_plan(study)
        wd = Workdir.resolve(workdir, tracking_uri, storage=storage)
        display = StudyProgress(len(runs), enabled=progress and sys.stdout.isatty())
        where = f"workdir {wd.root}" + (
            f", storage {redact(wd.storage)}" if wd.storage_override else ""
        )
        display.line(f"study [bold]{study.name}[/bold]: {len(runs)} runs, {where}")
        with display:
            outcome = run_study(
                study, runs, wd, address=address, max_parallel=max_parallel,
                retries=retries, progress=display,
            )  # fmt: skip
    display.line(
        f"done in {outcome.seconds:.1f}s: {outcome.count('finished')} trained, "
        f"{outcome.count('cached')} cached, {outcome.count('failed')} failed"
    )
    if not outcome.ok:
        raise typer.Exit(1)


@app.command()
def tune(
    spec: SpecArg,
    workdir: WorkdirOpt = None,
    tracking_uri: TrackingUriOption = None,
    set_: SetOption = None,
    allow_extends_outside: AllowExtendsOutsideOption = False,
    trials: Annotated[
        int | None,
        typer.Option("--trials", min=1, max=10_000, help="total trials (default: search.trials)"),
    ] = None,
    best: Annotated[
        bool, typer.Option("--best", help="print the best trial as a variant diff and exit")
    ] = False,
    address: AddressOpt = None,
    max_parallel: MaxParallelOpt = None,
    progress: ProgressOpt = True,
    storage: StorageOpt = None,
) -> None:
    """Optuna search over the spec's `search:` space; resumable with the same command."""
    from ablate.execution.progress import StudyProgress, print_rows
    from ablate.tune import best_variant_yaml, search_of
    from ablate.tune import tune as run_tune

    with user_errors(resume_hint="run `ablate tune` again to resume"):
        study = load_study_spec(spec, workdir, tracking_uri, set_, allow_extends_outside)
        search_of(study)  # a spec that cannot be tuned writes nothing
        wd = Workdir.resolve(workdir, tracking_uri, create=not best, storage=storage)
        if best:
            typer.echo(best_variant_yaml(study, wd), nl=False)
            return
        display = StudyProgress(0, enabled=progress and sys.stdout.isatty())
        with display:
            outcome = run_tune(
                study, wd, trials=trials, address=address, max_parallel=max_parallel,
                progress=display,
            )  # fmt: skip
    rows = [
        {"trial": t.number, "state": t.state, "value": t.value,
         **{k.rsplit(".", 1)[-1]: v for k, v in t.params.items()}}
        for t in outcome.trials
    ]  # fmt: skip
    print_rows(rows, tuple(rows[0]) if rows else ("trial",), title=f"tuning study {study.name}")
    if outcome.best is not None:
        typer.echo(
            f"best: trial {outcome.best.number} = {outcome.best.value:.4f} "
            f"({outcome.added} trials added in {outcome.seconds:.0f}s)"
        )


@app.command()
def ui(
    study: Annotated[
        str | None, typer.Argument(help="study name or spec: print its run-comparison page")
    ] = None,
    workdir: WorkdirOpt = None,
    tracking_uri: TrackingUriOption = None,
    port: Annotated[int, typer.Option(min=1, max=65535, help="port to serve on")] = 5000,
    allow_extends_outside: AllowExtendsOutsideOption = False,
) -> None:
    """Serve the MLflow UI over the work directory's store on 127.0.0.1 (a tracking server
    serves its own: its address is printed instead)."""
    from ablate.tracking.store import home_url
    from ablate.tracking_server import is_server_uri

    with user_errors():
        wd = Workdir.resolve(workdir, tracking_uri)
        server = wd.tracking_uri.rstrip("/") if is_server_uri(wd.tracking_uri) else None
        base = server or f"http://127.0.0.1:{port}"
        pages = None
        if study is not None:
            from ablate.spec.reading import extends_anywhere
            from ablate.tracking.ui import study_page

            with extends_anywhere(allow_extends_outside):
                pages = study_page(wd, study, base)
    lines = [f"experiments: {redact(home_url(base))}"]
    if pages is not None:
        lines = [f"compare the runs of {study}: {pages.comparison}",
                 f"the runs of {study}: {pages.experiment}"]  # fmt: skip
    lines.append("(these open MLflow's Model training view; its toggle at the top left switches)")
    if server is not None:
        typer.echo(f"MLflow UI of the tracking server: {redact(server)}")
        typer.echo("\n".join(lines))
        return
    # The store's URI travels in the environment (`mlflow ui` reads MLFLOW_BACKEND_STORE_URI):
    # a database password in argv is readable by every user of the machine (ps, /proc).
    env = {**os.environ, "MLFLOW_BACKEND_STORE_URI": wd.tracking_uri}
    cmd = [sys.executable, "-m", "mlflow", "ui"]
    # A local, single-user UI: one worker, and no server-side job runner (MLflow's GenAI jobs,
    # which ablate never submits). MLflow's defaults start 4 workers plus a job runner, each
    # importing MLflow: seconds of a laptop's CPU at every start, and slow to stop on SIGTERM.
    cmd += ["--host", "127.0.0.1", "--port", str(port), "--workers", "1"]
    env.setdefault("MLFLOW_SERVER_ENABLE_JOB_EXECUTION", "false")
    if wd.tracking_uri_override is None:
        cmd += ["--default-artifact-root", wd.artifact_root.as_uri()]
    typer.echo(f"MLflow UI on {base} (store {redact(wd.tracking_uri)})")
    typer.echo("\n".join(lines))
    sys.stdout.flush()
    _exec(cmd, env)


def _exec(
    cmd: list[str],
    env: dict[str, str],
    execve: Callable[[str, list[str], dict[str, str]], object] = os.execve,
) -> None:
    execve(cmd[0], cmd, env)


if __name__ == "__main__":
    app()
