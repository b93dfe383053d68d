"""Typer commands `ablate export` and `ablate import` (registered in ablate/cli/__init__.py).

Thin wrappers: the work is in ablate.tracking.export and ablate.tracking.bundle.load; errors map
to exit codes in ablate.cli.errors (a bad bundle or spec: exit 2, one line naming the file).
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from ablate.cli.errors import err, fail, user_errors
from ablate.cli.options import (
    AllowExtendsOutsideOption,
    TrackingUriOption,
    WorkdirOption,
    announce_study,
)
from ablate.workdir import Workdir


def export(
    study_or_spec: Annotated[
        str | None,
        typer.Argument(help="study name or spec file (.yaml); optional if only one study"),
    ] = None,
    out: Annotated[
        Path | None,
        typer.Option("--out", help="records folder (default reports/<study>/records)"),
    ] = None,
    workdir: WorkdirOption = None,
    tracking_uri: TrackingUriOption = None,
    checkpoints: Annotated[
        bool,
        typer.Option(
            "--checkpoints",
            help="also carry each finished run's final checkpoint (for a move between "
            "machines; large, never for committing)",
        ),
    ] = False,
    all_configs: Annotated[
        bool,
        typer.Option(
            "--all-configs",
            help="every configuration of the study, not only the spec's planned run keys",
        ),
    ] = False,
    allow_extends_outside: AllowExtendsOutsideOption = False,
) -> None:
    """Write a study's finished runs as run records (Parquet tables and a manifest).

    The same runs a report stands on: small enough to commit beside it, enough to recompute it
    anywhere (`ablate report --from DIR`) and to continue the study elsewhere (`ablate import`).
    """
    from ablate.spec.reading import extends_anywhere
    from ablate.tracking.export import export_study
    from ablate.tracking.mlflow_reader import MlflowReader

    with user_errors():
        wd = Workdir.resolve(workdir, tracking_uri, create=False)
        if not wd.store_exists:
            raise fail(f"no tracking store in {wd.root}: nothing to export")
        announce_study(study_or_spec, wd)
        with extends_anywhere(allow_extends_outside):
            done = export_study(
                MlflowReader(wd.tracking_uri),
                study_or_spec,
                out,
                all_configs=all_configs,
                checkpoints=checkpoints,
            )
    w = done.written
    typer.echo(
        f"exported {w.runs} run(s) of study {done.study} to {w.path} "
        f"({w.bytes / 1024:.1f} KiB, manifest sha256 {w.manifest_sha256[:16]})"
    )
    if done.unfinished:
        err.print(f"left out {done.unfinished} planned run(s) that have not finished")


def import_records(
    folder: Annotated[Path, typer.Argument(help="a records folder (ablate export / report)")],
    workdir: WorkdirOption = None,
    tracking_uri: TrackingUriOption = None,
    keep_mismatched: Annotated[
        bool,
        typer.Option(
            "--keep-mismatched",
            help="also store runs whose key this code does not plan (another code version or "
            "configuration): reports leave them out as another configuration",
        ),
    ] = False,
) -> None:
    """Load run records into this work directory's store, to continue a study here.

    Imported runs count as cached for `ablate run` and as measured for `ablate report`.
    Importing twice equals once; a damaged bundle imports nothing.
    """
    from ablate.tracking.bundle.load import import_bundle

    with user_errors():
        wd = Workdir.resolve(workdir, tracking_uri)
        result = import_bundle(wd, folder, keep_mismatched=keep_mismatched)
    for line in result.refused:
        err.print(f"refused {line}", highlight=False)
    for line in result.skipped:
        err.print(f"skipped {line}", highlight=False)
    typer.echo(
        f"study {result.study}: {len(result.imported)} run(s) imported, "
        f"{len(result.present)} already in the store, {len(result.refused)} refused "
        f"(manifest sha256 {result.manifest_sha256[:16]})"
    )
