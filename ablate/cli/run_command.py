"""`ablate run`: train and evaluate every pending run of a spec (ablate.execution.scheduler)."""

from __future__ import annotations

import sys

import typer

from ablate.cli.errors import user_errors
from ablate.cli.options import (
    AddressOpt,
    AllowExtendsOutsideOption,
    MaxParallelOpt,
    ProgressOpt,
    RetriesOpt,
    SetOption,
    SpecOrStudyArg,
    StorageOpt,
    TrackingUriOption,
    WorkdirOpt,
    load_study_spec,
)
from ablate.redact import redact
from ablate.workdir import Workdir


def run(
    spec: SpecOrStudyArg,
    workdir: WorkdirOpt = None,
    tracking_uri: TrackingUriOption = None,
    set_: SetOption = None,
    allow_extends_outside: AllowExtendsOutsideOption = False,
    address: AddressOpt = None,
    max_parallel: MaxParallelOpt = None,
    retries: RetriesOpt = 0,
    progress: ProgressOpt = True,
    storage: StorageOpt = None,
) -> None:
    """Train and evaluate every pending run; finished run keys are skipped (cached)."""
    from ablate.execution.progress import StudyProgress
    from ablate.execution.ray_init import stop_on_sigterm
    from ablate.execution.scheduler import run_study
    from ablate.plan.runs import plan as make_plan

    stop_on_sigterm()  # a scheduler's SIGTERM before Ray starts stops cleanly too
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
                study,
                runs,
                wd,
                address=address,
                max_parallel=max_parallel,
                retries=retries,
                progress=display,
            )
    display.line(
        f"done in {outcome.seconds:.1f}s: {outcome.count('finished')} trained, "
        f"{outcome.count('cached')} cached, {outcome.count('failed')} failed"
    )
    if not outcome.ok:
        raise typer.Exit(1)
