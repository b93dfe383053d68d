"""Is a study already complete? Answered from a sqlite MLflow store without importing MLflow.

Why: importing MLflow and its SQLAlchemy store takes ~2.7 s, most of a fully cached
``ablate run``, whose only question is whether anything is left to do. This module reads the
store's ``experiments``, ``runs`` and ``tags`` tables read-only with the standard library.

It can only ever *skip work the full path would also skip*. It answers only when every
planned slot (variant, task, seed, run key) is a FINISHED child run of the study's experiment,
nothing in that experiment is RUNNING (no stale runs to mark KILLED), and the study's parent run
is FINISHED with this very spec digest (so no tag would change). Anything else, including a
tracking server, a missing file or a schema these queries do not know, answers None and the
caller takes the MLflow path. tests/ablate/tracking/test_snapshot.py checks it against a store
written by MLflow itself.
"""

from __future__ import annotations

import sqlite3
from collections.abc import Iterable
from pathlib import Path
from urllib.parse import quote, unquote, urlparse

from ablate import vocab

Slot = tuple[str, str, int, str]  # (variant, task, seed, run_key), ray_exec.slot_of
_SLOT_TAGS = (
    vocab.TAG_KIND,
    vocab.TAG_VARIANT,
    vocab.TAG_TASK,
    vocab.TAG_SEED,
    vocab.TAG_RUN_KEY,
    vocab.TAG_SPEC_DIGEST,
)


def sqlite_path(tracking_uri: str) -> Path | None:
    """The database file of a ``sqlite:///`` URI, None for any other store.

    SQLAlchemy's form: ``sqlite:///relative.db`` and ``sqlite:////absolute.db``, i.e. the path
    is what follows the third slash.
    """
    parsed = urlparse(tracking_uri)
    if parsed.scheme != "sqlite" or parsed.netloc or len(parsed.path) < 2:
        return None
    return Path(unquote(parsed.path[1:])).resolve()


def completed_study(
    tracking_uri: str, study: str, slots: Iterable[Slot], digest: str
) -> dict[Slot, str] | None:
    """slot -> MLflow run id when the store shows `study` complete for these slots and this
    spec digest (see the module docstring); None whenever that cannot be shown."""
    db = sqlite_path(tracking_uri)
    if db is None or not db.is_file():
        return None
    try:
        rows = _study_rows(db, study)
    except sqlite3.Error:  # locked, damaged, or not the schema these queries expect
        return None
    if rows is None:
        return None
    statuses, tags = rows
    if any(status != "FINISHED" for status in statuses.values()):
        return None  # RUNNING (live or stale), FAILED or KILLED runs: the full path decides
    parents = [run for run, t in tags.items() if t.get(vocab.TAG_KIND) == vocab.KIND_STUDY]
    if len(parents) != 1 or tags[parents[0]].get(vocab.TAG_SPEC_DIGEST) != digest:
        return None
    finished: dict[Slot, str] = {}
    for run, t in tags.items():
        if t.get(vocab.TAG_KIND) != vocab.KIND_RUN:
            continue
        try:
            seed = int(t[vocab.TAG_SEED])
            finished[(t[vocab.TAG_VARIANT], t[vocab.TAG_TASK], seed, t[vocab.TAG_RUN_KEY])] = run
        except (KeyError, ValueError):
            return None
    wanted = list(slots)
    if not all(slot in finished for slot in wanted):
        return None
    return {slot: finished[slot] for slot in wanted}


def _study_rows(db: Path, study: str) -> tuple[dict[str, str], dict[str, dict[str, str]]] | None:
    """(run id -> status, run id -> {ablate tag: value}) of the active runs of the active
    experiment named `study`; None when there is no such experiment."""
    con = sqlite3.connect(f"file:{quote(db.as_posix())}?mode=ro", uri=True, timeout=1.0)
    try:
        exp = con.execute(
            "SELECT experiment_id FROM experiments WHERE name = ? AND lifecycle_stage = 'active'",
            (study,),
        ).fetchone()
        if exp is None:
            return None
        runs = con.execute(
            "SELECT run_uuid, status FROM runs "
            "WHERE experiment_id = ? AND lifecycle_stage = 'active'",
            (exp[0],),
        ).fetchall()
        marks = ",".join("?" * len(_SLOT_TAGS))
        tag_rows = con.execute(
            f"SELECT t.run_uuid, t.key, t.value FROM tags t JOIN runs r ON r.run_uuid = t.run_uuid "
            f"WHERE r.experiment_id = ? AND r.lifecycle_stage = 'active' AND t.key IN ({marks})",
            (exp[0], *_SLOT_TAGS),
        ).fetchall()
    finally:
        con.close()
    statuses = {run: status for run, status in runs}
    tags: dict[str, dict[str, str]] = {run: {} for run in statuses}
    for run, key, value in tag_rows:
        tags[run][key] = value
    return statuses, tags
