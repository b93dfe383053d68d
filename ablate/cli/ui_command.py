"""`ablate ui`: the MLflow UI over the work directory's store, or a tracking server's address."""

from __future__ import annotations

import os
import sys
from collections.abc import Callable
from typing import Annotated

import typer

from ablate.cli.errors import user_errors
from ablate.cli.options import (
    AllowExtendsOutsideOption,
    TrackingUriOption,
    WorkdirOpt,
)
from ablate.redact import redact
from ablate.workdir import Workdir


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
    from ablate.tracking.ui_launch import page_lines, ui_launch

    with user_errors():
        wd = Workdir.resolve(workdir, tracking_uri)
        launch = ui_launch(wd, port)
        pages = None
        if study is not None:
            from ablate.spec.reading import extends_anywhere
            from ablate.tracking.ui import study_page

            with extends_anywhere(allow_extends_outside):
                pages = study_page(wd, study, launch.base)
    lines = page_lines(launch.base, study, pages and pages.comparison, pages and pages.experiment)
    if launch.server is not None:
        typer.echo(f"MLflow UI of the tracking server: {redact(launch.server)}")
        typer.echo("\n".join(lines))
        return
    typer.echo(f"MLflow UI on {launch.base} (store {redact(wd.tracking_uri)})")
    typer.echo("\n".join(lines))
    sys.stdout.flush()
    _exec(launch.cmd, launch.env)


def _exec(
    cmd: list[str],
    env: dict[str, str],
    execve: Callable[[str, list[str], dict[str, str]], object] = os.execve,
) -> None:
    execve(cmd[0], cmd, env)
