"""`ablate schema`: the JSON Schema of a spec file, or the field reference of docs/specs.md.

Thin: ablate.spec.schema builds both. An editor's YAML extension reads the schema from a
comment on a spec's first line: ``# yaml-language-server: $schema=<path to spec.schema.json>``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer


def schema(
    markdown: Annotated[
        bool, typer.Option("--markdown", help="the field reference (docs/specs.md) instead")
    ] = False,
    out: Annotated[
        Path | None, typer.Option("--out", help="write to this file instead of stdout")
    ] = None,
) -> None:
    """Print the JSON Schema of a spec file: every field, its type, range, default, meaning
    and whether it is part of the run key (for an editor's completion and checks)."""
    from ablate.spec.schema import fields_markdown, schema_text

    text = fields_markdown() if markdown else schema_text()
    if out is None:
        typer.echo(text, nl=False)
    else:
        out.write_text(text, encoding="utf-8")
        typer.echo(f"wrote {out}")
