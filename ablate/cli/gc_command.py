"""Typer command `ablate gc` (registered in ablate/cli/__init__.py): argument parsing and the
table only; what is removed, and why that is safe, is ablate.execution.collect's."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Annotated

import typer

from ablate.cli.errors import user_errors
from ablate.cli.options import TrackingUriOption


def _size(n: float) -> str:
    """1,234 B / 12.3 MiB: bytes below a KiB exactly, larger sizes to one decimal."""
    if n < 1024:
        return f"{int(n):,} B"
    for unit in ("KiB", "MiB", "GiB"):
        n /= 1024
        if n < 1024 or unit == "GiB":
            break
    return f"{n:,.1f} {unit}"


def _shown(path: str, root: Path) -> str:
    """Paths inside the work directory relative to it (the table stays readable)."""
    try:
        return str(Path(path).relative_to(root))
    except ValueError:
        return path


def gc(
    study_or_spec: Annotated[
        str | None,
        typer.Argument(help="study name or spec file: only its runs' state (default: all)"),
    ] = None,
    workdir: Annotated[
        Path | None, typer.Option("--workdir", help="work directory (default ./.ablate)")
    ] = None,
    tracking_uri: TrackingUriOption = None,
    storage: Annotated[
        str | None,
        typer.Option("--storage", help="where run state lives, if not the work directory"),
    ] = None,
    dry_run: Annotated[
        bool, typer.Option("--dry-run", help="list what would be removed; remove nothing")
    ] = False,
) -> None:
    """Remove what finished studies no longer need: run directories whose checkpoint is in
    MLflow (verified), scratch of dead attempts, replay maps of rebuilt demo caches."""
    from rich.console import Console
    from rich.table import Table

    from ablate.execution.collect import collect
    from ablate.workdir import Workdir

    with user_errors():
        wd = Workdir.resolve(workdir, tracking_uri, create=False, storage=storage)
        result = collect(wd, study_or_spec, dry_run=dry_run)
    table = Table(title=f"ablate gc{' --dry-run' if dry_run else ''} in {wd.root}")
    table.add_column("path", overflow="fold")
    table.add_column("bytes", justify="right", no_wrap=True)
    table.add_column("why")
    for item in result.freed:
        table.add_row(_shown(item.path, wd.root), _size(item.bytes), item.why)
    if result.freed:
        Console(width=None if sys.stdout.isatty() else 200).print(table)
    verb = "would free" if dry_run else "freed"
    typer.echo(
        f"{verb} {_size(result.total)} ({result.total:,} bytes) in {len(result.freed)} items"
    )
    for item in result.kept:
        typer.echo(f"kept {_shown(item.path, wd.root)}: {item.why}")
