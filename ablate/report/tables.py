"""The per-task table: one row per task, one column per variant, category and overall averages.

Values are success rates in percent: the mean over seeds with the sample std (ddof=1) when a
cell has several seeds. Averages are unweighted over tasks, as in the paper; their std is the
sample std across seeds of the per-seed averages (the paper's LIBERO convention), computed on
the seeds every task of the group has. Cells that rest on fewer tasks or seeds than the rest of
their column are flagged ``partial`` and explained in the notes, never silently mixed in.
"""

from __future__ import annotations

import csv
import io
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
import pandas as pd

from ablate import vocab
from ablate.report.formatting import (
    fmt_number,
    machine_number,
    md_escape,
    tex_escape,
    tex_table_end,
)

CATEGORY_AVG, OVERALL = vocab.CATEGORY_AVG, vocab.OVERALL
OVERALL_AVG = "Overall Average"
MISSING_MD, MISSING_TEX = "–", "--"
RowKind = Literal["task", "category", "overall"]


@dataclass
class Cell:
    """One table value in percent; ``mean`` is None for a missing cell."""

    mean: float | None = None
    std: float | None = None
    seeds: int = 0
    partial: bool = False  # fewer seeds (or, for averages, tasks) than the rest of its column
    missing_tasks: int = 0  # averages only: tasks of the group this column has no value for
    best: bool = False
    low: float | None = None  # single-run cells: the run's 95% interval over its episodes
    high: float | None = None
    interim: bool = False  # rests on an unfinished run's latest evaluations


@dataclass
class Row:
    kind: RowKind
    category: str
    task: str
    cells: dict[str, Cell]


@dataclass
class PerTaskTable:
    columns: list[str]
    rows: list[Row]
    caption: str = ""
    notes: list[str] = field(default_factory=list)
    digits: int = 1
    label: str = "tab:per_task"
    study_status: str = ""  # interim | complete | unplanned, on every CSV row

    @property
    def categories(self) -> list[str]:
        return list(dict.fromkeys(r.category for r in self.rows if r.kind == "task"))


def per_seed_values(selected: pd.DataFrame) -> dict[tuple[str, str], dict[int, float]]:
    """(label, task) -> {seed: success %}; duplicate seeds (should not happen) are averaged."""
    out: dict[tuple[str, str], dict[int, float]] = {}
    if selected.empty:
        return out
    grouped = selected.groupby(["label", "task", "seed"], sort=False)["success"].mean()
    for (label, task, seed), value in grouped.items():
        out.setdefault((label, task), {})[int(seed)] = float(value) * 100.0
    return out


def _task_cell(values: dict[int, float] | None, max_seeds: int) -> Cell:
    if not values:
        return Cell()
    v = np.array(list(values.values()))
    std = float(v.std(ddof=1)) if v.size >= 2 else None
    return Cell(float(v.mean()), std, v.size, partial=v.size < max_seeds)


def group_cell(per_task: Sequence[dict[int, float] | None]) -> Cell:
    present = [p for p in per_task if p]
    if not present:
        return Cell()
    mean = float(np.mean([np.mean(list(p.values())) for p in present]))
    common = set.intersection(*(set(p) for p in present))
    all_seeds = set().union(*(set(p) for p in present))
    std = None
    if len(common) >= 2:
        per_seed = [np.mean([p[s] for p in present]) for s in sorted(common)]
        std = float(np.std(per_seed, ddof=1))
    missing = len(per_task) - len(present)
    return Cell(mean, std, len(common), missing > 0 or common != all_seeds, missing)


def _mark_interim(cells: dict[str, Cell], tasks: Sequence[str], interim: set) -> dict[str, Cell]:
    """An average that includes an interim cell is interim too."""
    for c, cell in cells.items():
        cell.interim = any((c, t) in interim for t in tasks)
    return cells


def build_per_task_table(
    selected: pd.DataFrame,
    columns: Sequence[str],
    categories: Mapping[str, str],
    digits: int = 1,
    intervals: Mapping[tuple[str, str], tuple[float, float]] | None = None,
) -> PerTaskTable:
    """Rows in ``categories`` order (task -> category); one category avg row per category when
    there is more than one category (with a single one it would repeat the overall row).

    ``intervals``: (label, task) -> (low, high) in percent, for cells one run stands behind.
    """
    values = per_seed_values(selected)
    intervals = intervals or {}
    interim = (
        set(selected.loc[selected["interim"].astype(bool), ["label", "task"]].itertuples(None))
        if len(selected) and "interim" in selected
        else set()
    )
    max_seeds = {
        c: max((len(v) for (lab, _), v in values.items() if lab == c), default=0) for c in columns
    }
    groups: dict[str, list[str]] = {}
    for task, category in categories.items():
        groups.setdefault(category, []).append(task)
    rows: list[Row] = []
    for category, tasks in groups.items():
        for task in tasks:
            cells = {c: _task_cell(values.get((c, task)), max_seeds[c]) for c in columns}
            for c, cell in cells.items():
                cell.low, cell.high = intervals.get((c, task), (None, None))
                cell.interim = (c, task) in interim
            rows.append(Row("task", category, task, cells))
        if len(groups) > 1:
            cells = {c: group_cell([values.get((c, t)) for t in tasks]) for c in columns}
            rows.append(
                Row("category", category, CATEGORY_AVG, _mark_interim(cells, tasks, interim))
            )
    all_tasks = list(categories)
    cells = {c: group_cell([values.get((c, t)) for t in all_tasks]) for c in columns}
    rows.append(Row("overall", OVERALL, OVERALL_AVG, _mark_interim(cells, all_tasks, interim)))
    return PerTaskTable(list(columns), rows, digits=digits)  # bold: ablate.report.best


# ----------------------------------------------------------------------------- rendering


def _cell_text(cell: Cell, digits: int, tex: bool) -> str:
    if cell.mean is None:
        return MISSING_TEX if tex else MISSING_MD
    mean = fmt_number(cell.mean, digits)
    ci = (
        ""
        if cell.low is None or cell.high is None
        else f" [{fmt_number(cell.low, digits)}, {fmt_number(cell.high, digits)}]"
    )
    if tex:
        text = mean if cell.std is None else f"${mean}\\pm{fmt_number(cell.std, digits)}$"
        text = f"\\bestcell{{{text}}}" if cell.best else text
        marks = ("\\dag" if cell.partial else "") + ("\\ddag" if cell.interim else "")
        return text + ci + (f"\\textsuperscript{{{marks}}}" if marks else "")
    text = mean if cell.std is None else f"{mean} ± {fmt_number(cell.std, digits)}"
    text = f"**{text}**" if cell.best else text
    return text + ci + ("†" if cell.partial else "") + ("‡" if cell.interim else "")


def _tasks(n: int) -> str:
    return f"{n} task" if n == 1 else f"{n} tasks"


def per_task_markdown(table: PerTaskTable) -> str:
    cols = table.columns
    lines = [f"**Table.** {table.caption}", ""]
    lines.append("| Task | " + " | ".join(md_escape(c) for c in cols) + " |")
    lines.append("|:--|" + "--:|" * len(cols))
    blank = " |" * len(cols)
    seen: set[str] = set()
    multi = len(table.categories) > 1
    for row in table.rows:
        if multi and row.kind == "task" and row.category not in seen:
            seen.add(row.category)
            n = sum(1 for r in table.rows if r.kind == "task" and r.category == row.category)
            lines.append(f"| ***{md_escape(row.category)} ({_tasks(n)})*** |{blank}")
        name = {
            "task": md_escape(row.task),
            "category": f"*{CATEGORY_AVG}*",
            "overall": f"**{OVERALL_AVG}**",
        }[row.kind]
        vals = [_cell_text(row.cells[c], table.digits, tex=False) for c in cols]
        lines.append(f"| {name} | " + " | ".join(vals) + " |")
    if table.notes:
        lines += ["", *(f"- {n}" for n in table.notes)]
    return "\n".join(lines) + "\n"


def per_task_csv(table: PerTaskTable) -> str:
    """category, task, one column per variant (mean success in percent, '' = missing), then
    per variant its sample std over seeds, the single-run interval and the interim flag."""
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    cols = table.columns
    extra = [f"{c} {detail}" for c in cols for detail in vocab.PER_TASK_DETAILS]
    writer.writerow(["category", "task", *cols, *extra, vocab.STUDY_STATUS_COLUMN])
    for row in table.rows:
        cells = [row.cells[c] for c in cols]
        details = [
            v
            for cell in cells
            for v in (
                machine_number(cell.std),
                machine_number(cell.low),
                machine_number(cell.high),
                str(cell.interim).lower() if cell.mean is not None else "",
            )
        ]
        writer.writerow(
            [
                row.category,
                row.task,
                *(machine_number(c.mean) for c in cells),
                *details,
                table.study_status,
            ]
        )
    return buf.getvalue()


TEX_PREAMBLE = (
    "% Generated by `ablate report`. Needs \\usepackage{booktabs} and \\usepackage[table]{xcolor};\n"
    "% the paper defines \\bestcell as \\cellcolor{bestblue}\\textbf{#1}.\n"
    "\\providecommand{\\bestcell}[1]{\\textbf{#1}}\n"
)


def per_task_latex(table: PerTaskTable) -> str:
    cols, width = table.columns, len(table.columns) + 1
    out = [TEX_PREAMBLE, "\\begin{table*}[t]", f"\\caption{{{tex_escape(table.caption)}}}"]
    out += [f"\\label{{{table.label}}}", "\\centering", "\\scriptsize"]
    out += ["\\setlength{\\tabcolsep}{3pt}", f"\\begin{{tabular}}{{@{{}}l{'c' * len(cols)}@{{}}}}"]
    out += ["\\toprule", "Task & " + " & ".join(tex_escape(c) for c in cols) + " \\\\", "\\midrule"]
    multi = len(table.categories) > 1
    current = None
    for row in table.rows:
        if row.kind == "task" and multi and row.category != current:
            if current is not None:
                out.append("\\midrule")
            current = row.category
            n = sum(1 for r in table.rows if r.kind == "task" and r.category == row.category)
            out.append(
                f"\\multicolumn{{{width}}}{{l}}{{\\textit{{{tex_escape(row.category)} "
                f"({_tasks(n)})}}}} \\\\"
            )
        if row.kind == "category":
            name = "\\rowcolor{gray!10}\n\\textit{" + CATEGORY_AVG + "}"
        elif row.kind == "overall":
            name = "\\midrule\n\\rowcolor{gray!20}\n\\textbf{" + OVERALL_AVG + "}"
        else:
            name = tex_escape(row.task)
        vals = [_cell_text(row.cells[c], table.digits, tex=True) for c in cols]
        out.append(f"{name} & " + " & ".join(vals) + " \\\\")
    out += tex_table_end(list(table.notes))
    return "\n".join(out) + "\n"
