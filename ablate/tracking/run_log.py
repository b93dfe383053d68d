"""What each open run already holds in the store, so that logging is idempotent.

A resumed run replays its journal and re-sends epochs that were logged before the
interruption; the first value logged for a (metric, step) is kept. Episode rows likewise, one
table per evaluation (``episodes/<epoch>.json``): an evaluation writes its own rows, never the
run's whole history again. :class:`RunLog` is that memory, read from the store when a run is
re-opened; :class:`ablate.tracking.tracker.Tracker` writes what it lets through.
"""

from __future__ import annotations

import tempfile
from collections.abc import Iterable
from typing import Any

from mlflow.entities import Metric, Run
from mlflow.tracking import MlflowClient

from ablate import vocab
from ablate.redact import redact
from ablate.tracking.results import read_episode_rows

EpisodeKey = tuple[Any, Any, Any, Any]  # (epoch, task, eval seed, env seed)
Tables = dict[int, dict[EpisodeKey, list[Any]]]  # epoch -> episode -> row


class TrackingError(RuntimeError):
    """The store holds something the tracker cannot read; continuing would lose records."""


class RunLog:
    """Per run id: the (metric, step) points and the episode rows the store holds."""

    def __init__(self, client: MlflowClient) -> None:
        self.client = client
        self._points: dict[str, set[tuple[str, int]]] = {}
        self._tables: dict[str, Tables] = {}

    def start_empty(self, run_id: str) -> None:
        """A run just created: it holds nothing."""
        self._points[run_id] = set()
        self._tables[run_id] = {}

    def load(self, run: Run) -> None:
        """A run re-opened: remember what it already holds, so replays do not duplicate it."""
        run_id = run.info.run_id
        done: set[tuple[str, int]] = set()
        for key in run.data.metrics:
            done.update((key, m.step) for m in self.client.get_metric_history(run_id, key))
        self._points[run_id] = done
        self._tables[run_id] = self._read_tables(run_id)

    def forget(self, run_id: str) -> None:
        """A run closed: a study's driver holds only its open runs' rows."""
        self._tables.pop(run_id, None)

    def new_points(self, run_id: str, points: list[Metric]) -> list[Metric]:
        """The points whose (key, step) the run does not hold yet, now counted as held."""
        done = self._points.setdefault(run_id, set())
        new = [m for m in points if (m.key, m.step) not in done]
        done.update((m.key, m.step) for m in new)
        return new

    def add_rows(self, run_id: str, rows: Iterable[dict[str, Any]]) -> dict[int, dict[str, Any]]:
        """Add episode rows (a replayed row adds nothing: the first is kept); returns the
        tables they changed, epoch -> the whole table to write."""
        if run_id not in self._tables:  # a run this log did not open: read what it holds
            self._tables[run_id] = self._read_tables(run_id)
        tables = self._tables[run_id]
        changed = {epoch for epoch in map(int, _add(tables, rows))}
        return {e: episode_table(tables[e].values()) for e in sorted(changed)}

    def _read_tables(self, run_id: str) -> Tables:
        """The run's episode tables as logged so far; {} only when it has none yet.

        A replay that extends an evaluation rewrites that evaluation's table from this copy, so
        a table that exists but cannot be read must stop the run (TrackingError) instead of
        being replaced by the new rows alone.
        """
        tables: Tables = {}
        with tempfile.TemporaryDirectory() as tmp:
            try:
                list(_add(tables, read_episode_rows(self.client, run_id, tmp)))
            except Exception as e:  # any failure: never let the next write shrink the record
                raise TrackingError(
                    f"run {run_id}: its episode tables exist but cannot be read "
                    f"({type(e).__name__}: {redact(str(e))}); refusing to overwrite them with "
                    f"partial tables"
                ) from e
        return tables


def _add(tables: Tables, rows: Iterable[dict[str, Any]]) -> Iterable[int]:
    """Add each row not yet in its epoch's table; yields the epoch of every row added."""
    for row in rows:
        key = (row["epoch"], row["task"], row["eval_seed"], row["seed"])
        table = tables.setdefault(int(row["epoch"]), {})
        if key not in table:
            table[key] = [row.get(c) for c in vocab.EPISODE_COLUMNS]
            yield int(row["epoch"])


def _order(values: list[Any]) -> tuple:
    return tuple((v is None, v) for v in values[:4])


def episode_table(values: Iterable[list[Any]]) -> dict[str, Any]:
    """One evaluation's episode table in MLflow's table format, rows in a fixed order."""
    return {"columns": list(vocab.EPISODE_COLUMNS), "data": sorted(values, key=_order)}


def episode_tables(rows: Iterable[dict[str, Any]]) -> dict[str, dict[str, Any]]:
    """Episode rows (any order, every evaluation) -> artifact path -> table, as the tracker
    writes them: one table per evaluated epoch, the first row of an episode kept."""
    tables: Tables = {}
    list(_add(tables, rows))
    return {episodes_artifact(e): episode_table(t.values()) for e, t in sorted(tables.items())}


def episodes_artifact(epoch: int) -> str:
    """Where the episode table of the evaluation at ``epoch`` is logged."""
    return f"{vocab.ARTIFACT_EPISODES_DIR}/{epoch}.json"
