"""`ablate tune`: an Optuna search over a spec's `search:` space (ablate.tune)."""

from __future__ import annotations

import sys
from typing import Annotated

import typer

from ablate.cli.errors import user_errors
from ablate.cli.options import (
    AddressOpt,
    AllowExtendsOutsideOption,
    MaxParallelOpt,
    ProgressOpt,
    SetOption,
    SpecOrStudyArg,
    StorageOpt,
    TrackingUriOption,
    WorkdirOpt,
    load_study_spec,
)
from ablate.workdir import Workdir


def tune(
    spec: SpecOrStudyArg,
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
                study,
                wd,
                trials=trials,
                address=address,
                max_parallel=max_parallel,
                progress=display,
            )
    rows = [
        {
            "trial": t.number,
            "state": t.state,
            "value": t.value,
            **{k.rsplit(".", 1)[-1]: v for k, v in t.params.items()},
        }
        for t in outcome.trials
    ]
    print_rows(rows, tuple(rows[0]) if rows else ("trial",), title=f"tuning study {study.name}")
    if outcome.best is not None:
        typer.echo(
            f"best: trial {outcome.best.number} = {outcome.best.value:.4f} "
            f"({outcome.added} trials added in {outcome.seconds:.0f}s)"
        )
