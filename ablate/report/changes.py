"""`changes.{md,csv}`: what each variant of a report changes against the method.

A summary row says how much a variant moves success; this table says what the variant *is*: its
resolved config keys that differ from the method's (ablate.plan.diff, the comparison `ablate
diff` prints) and its parameter count against the method's. The Markdown table stays short (a
few keys per variant, then how many more); the CSV lists every key, one row per (variant, key).
Written only when the report stands on a spec (its own or the recorded one) that names the
method as a variant.
"""

from __future__ import annotations

import csv
import io
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from ablate.plan.diff import VariantDiff, diffs_against, format_value
from ablate.report.formatting import md_escape, write_formats

if TYPE_CHECKING:
    from ablate.spec.models import StudySpec

SHOWN = 3  # keys per variant in the Markdown table; the rest are counted


@dataclass(frozen=True)
class ChangesTable:
    study: str
    method: str
    rows: list[tuple[str, VariantDiff]]  # (axis, the variant against the method)


def changes_table(spec: StudySpec | None, method: str | None) -> ChangesTable | None:
    """Every other variant against ``method`` (None: no spec, or the method is no variant)."""
    if spec is None or method is None or method not in {v.name for v in spec.variants}:
        return None
    rows = list(diffs_against(spec, method))
    return ChangesTable(spec.name, method, rows) if rows else None


def _change_text(d: VariantDiff, study: str) -> str:
    if not d.changes:
        return "nothing: the same configuration (same run keys)"
    parts = [f"`{c.key}`: {format_value(c.a)} → {format_value(c.b)}" for c in d.changes[:SHOWN]]
    more = len(d.changes) - SHOWN
    if more > 0:
        parts.append(f"{more} more (`ablate diff {study} {d.a} {d.b}`)")
    return "; ".join(parts)


def changes_markdown(table: ChangesTable) -> str:
    m = md_escape(table.method)
    lines = [
        f"**Table.** What each variant changes vs the method ({m}): the keys of its resolved "
        f"config that differ from the method's, and its parameter count against the method's.",
        "",
        f"| Variant | Axis | Changes vs {m} | Params vs {m} |",
        "|:--|:--|:--|--:|",
    ]
    for axis, d in table.rows:
        delta = f"{d.params_delta:+,}" if d.params_delta else "0"
        text = md_escape(_change_text(d, table.study)).replace("\\*", "*")
        lines.append(f"| {md_escape(d.b)} | {md_escape(axis)} | {text} | {delta} |")
    return "\n".join(lines) + "\n"


def changes_csv(table: ChangesTable) -> str:
    """variant, axis, key, the method's value, the variant's value, params delta: every key."""
    out = io.StringIO()
    writer = csv.writer(out, lineterminator="\n")
    writer.writerow(["variant", "axis", "key", table.method, "value", "params_delta"])
    for axis, d in table.rows:
        for c in d.changes or [None]:
            key, a, b = ("", "", "") if c is None else (c.key, format_value(c.a), format_value(c.b))
            writer.writerow([d.b, axis, key, a, b, d.params_delta])
    return out.getvalue()


def write_changes(
    spec: StudySpec | None, method: str | None, out_dir: Path, formats: Sequence[str]
) -> list[Path]:
    """``changes.md`` / ``changes.csv`` for the formats asked (tex has no such table)."""
    table = changes_table(spec, method)
    if table is None:
        return []
    writers = {"md": changes_markdown, "csv": changes_csv}
    return write_formats(out_dir, "changes", writers, table, formats)
