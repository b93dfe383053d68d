"""`ablate diff SPEC A B` (registered in ablate/cli/__init__.py): what variant B changes against
variant A, key by key, and its parameter count. The comparison is ablate.plan.diff's."""

from __future__ import annotations

import json
from typing import Annotated

import typer
from rich.markup import escape

from ablate.cli.errors import user_errors
from ablate.cli.options import (
    AllowExtendsOutsideOption,
    SpecOrStudyArg,
    TrackingUriOption,
    load_study_spec,
)
from ablate.cli.report import WorkdirOption


def diff(
    spec: SpecOrStudyArg,
    a: Annotated[str, typer.Argument(help="variant A (e.g. the method)", show_default=False)],
    b: Annotated[str, typer.Argument(help="variant B, compared with A", show_default=False)],
    workdir: WorkdirOption = None,
    tracking_uri: TrackingUriOption = None,
    allow_extends_outside: AllowExtendsOutsideOption = False,
    json_: Annotated[bool, typer.Option("--json", help="print JSON instead of a table")] = False,
) -> None:
    """The flattened config keys where variants A and B differ, and the parameter-count
    difference (the counts `ablate plan` shows)."""
    from ablate.execution.progress import print_rows
    from ablate.plan.diff import diff_variants

    with user_errors():
        study = load_study_spec(spec, workdir, tracking_uri, None, allow_extends_outside)
        result = diff_variants(study, a, b)
    if json_:
        typer.echo(json.dumps(result.to_json(), indent=2))
        return
    if not result.changes:
        typer.echo(f"{b} and {a} resolve to the same configuration (the same run keys)")
    else:
        rows = [{k: escape(v) for k, v in row.items()} for row in result.rows()]
        n = len(rows)
        title = f"study {study.name}: {b} vs {a}, {n} key{' differs' if n == 1 else 's differ'}"
        print_rows(rows, ("key", a, b), title=title)
    typer.echo(result.params_line())
