"""Terminal feedback for a study: one live line per active run and an overall bar.

Lifecycle lines (cached, finished, failed ...) are printed above the live display so they stay
in the scroll-back and in captured output (a non-terminal gets only these lines).
"""

from __future__ import annotations

import sys
from collections.abc import Sequence
from types import TracebackType
from typing import Any

from rich.console import Console
from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    TaskID,
    TextColumn,
    TimeElapsedColumn,
)
from rich.table import Table

from ablate.plan.runs import RunSpec

_STYLE = {
    "cached": "cyan",
    "finished": "green",
    "failed": "red",
    "killed": "yellow",
    "retry": "yellow",
    "pruned": "magenta",
}


class StudyProgress:
    """Receives scheduler callbacks; purely cosmetic, never affects run state."""

    def __init__(self, total: int, console: Console | None = None, enabled: bool = True) -> None:
        self.console = console or Console()
        self.enabled = enabled
        self._progress = Progress(
            TextColumn("{task.description}"),
            BarColumn(bar_width=24),
            MofNCompleteColumn(),
            TextColumn("{task.fields[info]}"),
            TimeElapsedColumn(),
            console=self.console,
            transient=True,
            disable=not enabled,
        )
        self._overall = self._progress.add_task("study", total=total, info="")
        self._runs: dict[str, TaskID] = {}
        self._info: dict[str, dict[str, str]] = {}

    def __enter__(self) -> StudyProgress:
        self._progress.start()
        return self

    def __exit__(
        self, et: type[BaseException] | None, e: BaseException | None, tb: TracebackType | None
    ) -> None:
        self._progress.stop()

    def add_total(self, runs: int) -> None:
        """Grow the overall bar (``ablate tune`` plans its runs one batch of trials at a time)."""
        total = self._progress.tasks[self._overall].total or 0
        self._progress.update(self._overall, total=total + runs)

    def line(self, text: str) -> None:
        self.console.print(text, highlight=False, soft_wrap=True)

    def note(self, run: RunSpec, status: str, detail: str = "") -> None:
        """A persistent line about one run; terminal statuses also advance the overall bar."""
        style = _STYLE.get(status, "white")
        extra = f"  {detail}" if detail else ""
        self.line(
            f"[{style}]{status:<9}[/{style}] {run.name}  [dim]{run.run_key[:12]}[/dim]{extra}"
        )
        if status in ("cached", "finished", "failed", "killed", "pruned"):
            self._progress.advance(self._overall)
            task = self._runs.pop(run.run_key, None)
            if task is not None:
                self._progress.remove_task(task)

    def started(self, run: RunSpec) -> None:
        """A worker began ``run`` (again, after a retry): give it a live line."""
        if run.run_key not in self._runs:
            self._runs[run.run_key] = self._progress.add_task(
                f"  {run.name}", total=run.train.epochs, info="starting"
            )
            self._info[run.run_key] = {}

    def update(
        self,
        run_key: str,
        epoch: int | None = None,
        loss: float | None = None,
        success: float | None = None,
    ) -> None:
        """New training metrics (epoch, loss) or a new evaluation (mean success) of a run."""
        task = self._runs.get(run_key)
        if task is None:
            return
        info = self._info[run_key]
        if loss is not None:
            info["loss"] = f"loss {loss:.4f}"
        if success is not None:
            info["success"] = f"success {success:.2f}"
        self._progress.update(task, completed=epoch, info=" ".join(info.values()))


def print_rows(
    rows: Sequence[dict[str, Any]],
    columns: Sequence[str],
    title: str = "",
    console: Console | None = None,
) -> None:
    """A plain rich table of dict rows (plan, status); statuses get their colour."""
    table = Table(title=title or None, show_lines=False)
    for col in columns:
        table.add_column(col, justify="right" if col in ("seed", "params", "runs") else "left")
    for row in rows:
        cells = []
        for col in columns:
            value = row.get(col, "")
            if col == "params" and isinstance(value, int):
                value = f"{value:,}"
            elif col == "run_key":
                value = str(value)[:12]
            elif col == "status":
                style = _STYLE.get(str(value), "white")
                value = f"[{style}]{value}[/{style}]"
            cells.append(str(value))
        table.add_row(*cells)
    # Not a terminal (pipes, CI): rich would wrap to 80 columns and truncate run keys.
    (console or Console(width=None if sys.stdout.isatty() else 160)).print(table)
