"""Typer command `ablate eval RUN|CHECKPOINT` (registered in ablate/cli/__init__.py).

Thin: arguments in, ablate.execution.reeval does the work, ablate.report.extras the lines
printed. A target that is not a finished run of the store is one line on stderr, exit 2.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from ablate.cli.errors import fail, user_errors
from ablate.cli.options import TrackingUriOption
from ablate.workdir import Workdir


def eval_command(
    target: Annotated[
        str,
        typer.Argument(
            help="a finished run: run key (or a unique prefix), MLflow run id, or its checkpoint "
            "file",
            show_default=False,
        ),
    ],
    episodes: Annotated[
        int | None, typer.Option("--episodes", min=1, max=10_000, help="episodes per task")
    ] = None,
    eval_seed: Annotated[
        int | None,
        typer.Option(
            "--eval-seed",
            min=0,
            max=2**31 - 1,
            help="env seed of the first episode (episode i: seed + i); default: the study's",
        ),
    ] = None,
    tasks: Annotated[
        str | None,
        typer.Option("--tasks", help="comma-separated tasks (default: the run's own)"),
    ] = None,
    record: Annotated[
        int, typer.Option("--record", min=0, max=1_000, help="episodes per task to video")
    ] = 0,
    workdir: Annotated[
        Path | None, typer.Option("--workdir", help="work directory (default ./.ablate)")
    ] = None,
    tracking_uri: TrackingUriOption = None,
) -> None:
    """Evaluate a finished run's checkpoint again (other episodes, seeds or tasks), stored as a
    tagged child run of it and printed with 95% Jeffreys intervals."""
    from ablate.execution.reeval import EvalRequest, EvalTargetError, reevaluate
    from ablate.report.extras import extra_eval_lines

    names = tuple(t.strip() for t in (tasks or "").split(",") if t.strip())
    request = EvalRequest(episodes=episodes, eval_seed=eval_seed, tasks=names, record=record)
    with user_errors():
        wd = Workdir.resolve(workdir, tracking_uri, create=False)
        try:
            extra = reevaluate(wd, target, request)
        except EvalTargetError as e:
            raise fail(str(e)) from None
    for line in extra_eval_lines(extra):
        typer.echo(line)
