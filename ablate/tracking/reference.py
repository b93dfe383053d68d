"""Published numbers as reference runs, so a report shows measured variants beside them.

CSV format (wide, one header row, UTF-8)::

    category,task,DP3*,Ours*,RDT
    Single-Arm Object Handling,adjust_bottle,95,100,81
    Single-Arm Object Handling,grab_roller,82,100,74

- ``task`` (required): the benchmark's task name, one row per task.
- ``category`` (optional): the task's category; the report groups rows by it.
- every other column is one system; values are success rates in percent (0-100); an empty
  cell means the source did not report that task.
- rows whose task is ``Category Avg.`` or whose category is ``Overall`` are skipped, so a
  ``per_task.csv`` written by ``ablate report`` can be imported again (a " (published)"
  suffix on a column name is dropped, and its "<column> std|ci_low|ci_high|interim" detail
  columns are skipped, for the same reason).

Each system becomes one MLflow run of the study with kind ``reference`` and
``ablate.imported = true``: task ``mixed``, seed 0, one evaluation at epoch 0. Re-importing a
system replaces its earlier reference run. Reports label these columns "(published)" and take
their values as published, whatever checkpoint rule the report applies to measured runs.
"""

from __future__ import annotations

import csv
import json
import math
import re
import time
from dataclasses import dataclass, field
from pathlib import Path

from mlflow.entities import Metric
from mlflow.tracking import MlflowClient

from ablate import vocab
from ablate.tracking import store as store
from ablate.tracking.results import PUBLISHED_SUFFIX, quote
from core_policy.digest import sha256_of

REFERENCE_EPOCH = 0
DEFAULT_AXIS = vocab.DEFAULT_REFERENCE_AXIS
_TASK_NAME = re.compile(r"[\w\-. :/]+")


class ReferenceImportError(ValueError):
    """A reference CSV that cannot be imported; the message names the file, row and column."""


@dataclass
class ReferenceTable:
    """A parsed reference CSV: values[system][task] in percent (tasks in file order)."""

    source: str
    systems: list[str]
    tasks: list[str] = field(default_factory=list)
    categories: dict[str, str] = field(default_factory=dict)
    values: dict[str, dict[str, float]] = field(default_factory=dict)


def _number(text: str, where: str) -> float | None:
    text = text.strip().rstrip("%").strip()
    if not text:
        return None
    try:
        value = float(text)
    except ValueError:
        raise ReferenceImportError(f"{where}: {text!r} is not a number") from None
    if not math.isfinite(value) or not 0 <= value <= 100:
        raise ReferenceImportError(f"{where}: {text!r} is not a success rate in percent (0-100)")
    return value


def read_reference_csv(path: str | Path) -> ReferenceTable:
    """Parse and validate a wide reference CSV (format in the module docstring)."""
    path = Path(path)
    if not path.is_file():
        raise ReferenceImportError(f"{path}: no such file")
    try:
        return _read_reference_csv(path)
    except UnicodeDecodeError as e:
        raise ReferenceImportError(f"{path}: not UTF-8 text (byte offset {e.start})") from None
    except csv.Error as e:
        raise ReferenceImportError(f"{path}: not a readable CSV: {e}") from None
    except OSError as e:
        raise ReferenceImportError(f"{path}: cannot read: {e.strerror}") from None


def _read_reference_csv(path: Path) -> ReferenceTable:
    with path.open(newline="", encoding="utf-8-sig") as fh:
        reader = csv.reader(fh)
        header = [h.strip() for h in next(reader, [])]
        lower = [h.lower() for h in header]
        if "task" not in lower:
            raise ReferenceImportError(f"{path}: header needs a 'task' column, got {header}")
        ti = lower.index("task")
        ci = lower.index("category") if "category" in lower else None
        details = {f"{h} {d}" for h in header for d in vocab.PER_TASK_DETAILS}
        details.add(vocab.STUDY_STATUS_COLUMN)
        sys_cols = [i for i in range(len(header)) if i not in (ti, ci) and header[i] not in details]
        if not sys_cols:
            raise ReferenceImportError(f"{path}: no system columns after category/task")
        names = [header[i].removesuffix(PUBLISHED_SUFFIX).strip() for i in sys_cols]
        if len(set(names)) != len(names) or not all(names):
            raise ReferenceImportError(f"{path}: system column names must be unique and non-empty")
        table = ReferenceTable(str(path), names, values={n: {} for n in names})
        for lineno, row in enumerate(reader, start=2):
            if not any(cell.strip() for cell in row):
                continue
            row = row + [""] * (len(header) - len(row))
            task = row[ti].strip()
            category = row[ci].strip() if ci is not None else ""
            if task == vocab.CATEGORY_AVG or category == vocab.OVERALL or not task:
                continue
            if not _TASK_NAME.fullmatch(task):
                raise ReferenceImportError(
                    f"{path}:{lineno}: task {task!r} may only contain letters, digits, spaces "
                    f"and _ - . : / (it becomes an MLflow metric name)"
                )
            if task in table.categories:
                raise ReferenceImportError(f"{path}:{lineno}: task {task!r} appears twice")
            table.tasks.append(task)
            table.categories[task] = category
            for i, name in zip(sys_cols, names, strict=True):
                value = _number(row[i], f"{path}:{lineno}, column {name!r}")
                if value is not None:
                    table.values[name][task] = value
    if not table.tasks:
        raise ReferenceImportError(f"{path}: no task rows")
    return table


def _experiment_id(client: MlflowClient, study: str, artifact_location: str | None) -> str:
    """The experiment of the study's existing runs, else one named after the study."""
    runs = store.search_all_runs(client, f"tags.`{vocab.TAG_STUDY}` = {quote(study)}")
    if runs:
        return runs[0].info.experiment_id
    exp_id = store.get_or_create_experiment(client, study, artifact_location)
    assert exp_id is not None
    return exp_id


def import_reference(
    tracking_uri: str,
    study: str,
    path: str | Path,
    axis: str = DEFAULT_AXIS,
    artifact_location: str | None = None,
    benchmark: str | None = None,
    stands_for: dict[str, str] | None = None,
) -> list[str]:
    """Import every system of a reference CSV as a reference run of ``study``; returns run ids.

    ``benchmark``: the numbers were measured on another benchmark (its name, as the report
    prints it): they stand beside the study's own results, never among them. ``stands_for``:
    CSV column -> the study's variant that system is (e.g. ``{"DP3*": "dp3"}``).
    Start times are spaced 1 ms apart so that reports keep the CSV's column order.
    """
    table = read_reference_csv(path)
    stands_for = dict(stands_for or {})
    targets = list(stands_for.values())
    twice = sorted({v for v in targets if targets.count(v) > 1})
    if twice:
        raise ReferenceImportError(
            f"{path}: more than one column mapped to {', '.join(map(repr, twice))}: "
            f"a variant stands for one system of a benchmark"
        )
    unknown = sorted(set(stands_for) - set(table.systems))
    if unknown:
        raise ReferenceImportError(
            f"{path}: no column {', '.join(map(repr, unknown))} to map "
            f"(columns: {', '.join(table.systems)})"
        )
    client = MlflowClient(tracking_uri)
    exp_id = _experiment_id(client, study, artifact_location)
    _delete_previous(client, study, table.systems, benchmark)
    start = int(time.time() * 1000)
    run_ids = []
    for i, system in enumerate(table.systems):
        values = table.values[system]
        digest = sha256_of([system, values])
        tags = {
            vocab.TAG_KIND: vocab.KIND_REFERENCE,
            vocab.TAG_STUDY: study,
            vocab.TAG_VARIANT: system,
            vocab.TAG_AXIS: axis,
            vocab.TAG_TASK: vocab.MIXED,
            vocab.TAG_SEED: "0",
            vocab.TAG_IMPORTED: "true",
            vocab.TAG_RUN_KEY: f"reference-{digest[:16]}",
            vocab.TAG_SOURCE: Path(path).name,
            vocab.TAG_CATEGORIES: json.dumps({t: table.categories[t] for t in values}),
        }
        if benchmark:  # one variant per (system, benchmark): DP on DexArt is not DP elsewhere
            tags[vocab.TAG_VARIANT] = f"{system} @ {benchmark}"
            tags[vocab.TAG_REFERENCE_BENCHMARK] = benchmark
            tags[vocab.TAG_REFERENCE_SYSTEM] = system
        if system in stands_for:
            tags[vocab.TAG_REFERENCE_OF] = stands_for[system]
        where = f"{benchmark}, published" if benchmark else "published"
        run = client.create_run(
            exp_id, start_time=start + i, tags=tags, run_name=f"{system} ({where})"
        )
        metrics = [
            Metric(vocab.METRIC_TASK_SUCCESS.format(task=t), v / 100.0, start + i, REFERENCE_EPOCH)
            for t, v in values.items()
        ]
        for j in range(0, len(metrics), 500):
            client.log_batch(run.info.run_id, metrics=metrics[j : j + 500])
        client.set_terminated(run.info.run_id, "FINISHED", end_time=start + i)
        run_ids.append(run.info.run_id)
    return run_ids


def _delete_previous(
    client: MlflowClient, study: str, systems: list[str], benchmark: str | None
) -> None:
    """Soft-delete earlier imports of the same systems on the same benchmark, so a re-import
    replaces them (DP on DexArt and DP on the real robot are two systems' numbers)."""
    query = f"tags.`{vocab.TAG_STUDY}` = {quote(study)} and tags.`{vocab.TAG_KIND}` = 'reference'"
    for run in store.search_all_runs(client, query):
        tags = run.data.tags
        system = tags.get(vocab.TAG_REFERENCE_SYSTEM, tags.get(vocab.TAG_VARIANT))
        if system in systems and tags.get(vocab.TAG_REFERENCE_BENCHMARK) == benchmark:
            client.delete_run(run.info.run_id)
