"""The studies of a local sqlite store, read with sqlite3 directly: no MLflow import.

Importing MLflow and opening its store takes one to two seconds; a command given a study's
name needs to know at once whether the study exists (and which do). For the work directory's
own sqlite file that is one read-only query; any other store (a server, PostgreSQL), or a file
whose schema is not MLflow's, answers None and the caller asks MLflow.
"""

from __future__ import annotations

import sqlite3
from contextlib import closing

from ablate import vocab

_PREFIX = "sqlite:///"
_STUDIES = """
SELECT DISTINCT t.value FROM tags t
JOIN runs r ON r.run_uuid = t.run_uuid
JOIN experiments e ON e.experiment_id = r.experiment_id
WHERE t.key = ? AND r.lifecycle_stage = 'active' AND e.lifecycle_stage = 'active'
"""


def study_names(tracking_uri: str) -> list[str] | None:
    """Every study with an active run in a sqlite store, sorted; None: ask MLflow."""
    if not tracking_uri.startswith(_PREFIX) or "?" in tracking_uri:
        return None
    path = tracking_uri[len(_PREFIX) :]
    try:
        with closing(sqlite3.connect(f"file:{path}?mode=ro", uri=True, timeout=5)) as con:
            rows = con.execute(_STUDIES, (vocab.TAG_STUDY,)).fetchall()
    except sqlite3.Error:
        return None
    return sorted({value for (value,) in rows if value})
