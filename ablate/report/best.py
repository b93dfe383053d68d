"""Which value a table may set in bold: the highest of its row only where it is resolved.

A bold "best" reads as a win. A row's highest mean is bold only when it is resolved above every
other value of the row: its paired Δ against each has a 95% interval above 0 (per task, the
per-task verdict, Holm-adjusted over the tasks; overall, the overall interval). Requiring every
pairwise comparison is an intersection-union test, valid without a multiplicity adjustment.
Where nothing is resolved (one seed, 20 episodes: most ablation tables) nothing is bold.
"""

from __future__ import annotations

from collections.abc import Sequence

from ablate.report.formatting import round_half_up
from ablate.report.summary import SummaryRow
from ablate.report.tables import Cell, PerTaskTable
from ablate.report.uncertainty import DeltaResult, Posterior


class ResolvedBest:
    """Answers "is this label resolved above those?" from one posterior (deltas cached)."""

    def __init__(self, posterior: Posterior) -> None:
        self.posterior = posterior
        self._deltas: dict[tuple[str, str], DeltaResult | None] = {}

    def _delta(self, x: str, y: str) -> DeltaResult | None:
        if (x, y) not in self._deltas:
            self._deltas[(x, y)] = self.posterior.delta(x, y)
        return self._deltas[(x, y)]

    def above_all(self, label: str, others: Sequence[str], task: str | None = None) -> bool:
        """``label`` resolved better than each of ``others`` (on ``task``, or overall)."""
        if not others:
            return False
        for other in others:
            delta = self._delta(label, other)
            if delta is None:
                return False
            if task is None:
                if delta.verdict != "better":
                    return False
            elif not any(t.task == task and t.verdict == "better" for t in delta.tasks):
                return False
        return True

    def mark(self, cells: dict[str, Cell], digits: int, task: str | None) -> None:
        """Bold the row's highest displayed mean if it is unique and resolved (see above)."""
        for cell in cells.values():
            cell.best = False
        shown = {
            k: round_half_up(c.mean, digits)
            for k, c in cells.items()
            if c.mean is not None and not c.missing_tasks
        }
        if len(shown) < 2:
            return
        top = max(shown.values())
        leaders = [k for k, v in shown.items() if v == top]
        if len(leaders) != 1:
            return
        others = [k for k in shown if k != leaders[0]]
        cells[leaders[0]].best = self.above_all(leaders[0], others, task)

    def mark_table(self, table: PerTaskTable) -> None:
        """Task rows by their tasks' Δ, the overall row by the overall Δ; a category average
        has no interval of its own here, so it is never bold."""
        for row in table.rows:
            if row.kind == "category":
                for cell in row.cells.values():
                    cell.best = False
            else:
                self.mark(row.cells, table.digits, row.task if row.kind == "task" else None)

    def mark_summary(self, rows: Sequence[SummaryRow], digits: int) -> None:
        """Per axis section: its highest overall success, if resolved above the section's rest."""
        sections: dict[str, list[SummaryRow]] = {}
        for row in rows:
            sections.setdefault(row.axis, []).append(row)
        for section in sections.values():
            cells = {
                str(i): Cell(r.success.mean, missing_tasks=r.success.missing_tasks)
                for i, r in enumerate(section)
            }
            labels = {str(i): r.info.label for i, r in enumerate(section)}
            shown = {k: c for k, c in cells.items() if c.mean is not None and not c.missing_tasks}
            top = max((round_half_up(c.mean, digits) for c in shown.values()), default=None)
            leaders = [k for k, c in shown.items() if round_half_up(c.mean, digits) == top]
            for row in section:
                row.best = False
            if top is None or len(leaders) != 1 or len(shown) < 2:
                continue
            others = [labels[k] for k in shown if k != leaders[0]]
            section[int(leaders[0])].best = self.above_all(labels[leaders[0]], others)


RULE = (
    "A value is bold only where it is the row's highest and resolved above every other value of "
    "the row (its paired 95% interval against each excludes 0); nothing is bold where nothing is "
    "resolved."
)
