"""``ablate status [STUDY] [--watch | --json]``: a study's runs from any shell, read-only.

Everything shown is read from the tracking store (:mod:`ablate.tracking.watch`); the command
never writes to it, so it may follow a study that a driver on another machine is running.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING, Annotated

import typer

from ablate.cli.errors import user_errors
from ablate.cli.options import (
    AllowExtendsOutsideOption,
    SetOption,
    TrackingUriOption,
    load_study_spec,
)
from ablate.cli.report import WorkdirOption
from ablate.workdir import Workdir

if TYPE_CHECKING:
    from ablate.plan.runs import RunSpec
    from ablate.tracking.watch import StudyView


def status(
    study: Annotated[
        str | None, typer.Argument(help="study spec or name; omit for a summary of every study")
    ] = None,
    workdir: WorkdirOption = None,
    tracking_uri: TrackingUriOption = None,
    set_: SetOption = None,
    allow_extends_outside: AllowExtendsOutsideOption = False,
    json_: Annotated[bool, typer.Option("--json", help="print the view once, as JSON")] = False,
    watch: Annotated[
        bool, typer.Option("--watch", help="refresh until the study is done (Ctrl-C stops)")
    ] = False,
    interval: Annotated[
        float, typer.Option("--interval", min=0.1, max=3600, help="seconds between refreshes")
    ] = 3.0,
) -> None:
    """A study's runs (state, epoch, loss, success, time left, estimated finish), or a summary
    of every study in the store; read-only, from any machine that reaches the store."""
    from ablate.execution.progress import print_rows

    with user_errors():
        wd = Workdir.resolve(workdir, tracking_uri, create=False)  # status only reads
        if study is None:
            from ablate.tracking.watch import study_summaries

            rows = study_summaries(wd) if wd.store_exists else []
            if json_:
                typer.echo(json.dumps(rows, indent=2))
            else:
                columns = ("study", "runs", "finished", "running", "failed", "killed")
                print_rows(rows, columns, title=f"studies in {wd.root}")
            return
        from ablate.plan.runs import plan

        spec = load_study_spec(study, workdir, tracking_uri, set_, allow_extends_outside)
        planned = plan(spec)
        view = _view(wd, spec.name, planned)
    if json_:
        typer.echo(json.dumps(view.to_json(), indent=2))
    elif watch:
        _watch(view, lambda: _view(wd, spec.name, planned), interval)
    else:
        _print(view)


def _view(wd: Workdir, study: str, planned: Sequence[RunSpec]) -> StudyView:
    from ablate.tracking.watch import study_view

    with user_errors():
        return study_view(wd, study, planned)


def _print(view: StudyView) -> None:
    from rich.console import Console

    from ablate.tracking.watch import render

    Console().print(render(view))


def _watch(view: StudyView, refresh: Callable[[], StudyView], interval: float) -> None:
    """Redraw every ``interval`` seconds until the study is done; Ctrl-C ends it (exit 0)."""
    from rich.console import Console
    from rich.live import Live

    from ablate.tracking.watch import render

    try:
        with Live(render(view), console=Console(), auto_refresh=False) as live:
            while not view.done:
                time.sleep(interval)
                view = refresh()
                live.update(render(view), refresh=True)
    except KeyboardInterrupt:
        return
