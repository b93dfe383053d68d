"""A work directory's sqlite store exists whole or not at all (tracking/store.py): a driver
SIGKILLed while MLflow builds a fresh store's tables used to leave an ``mlflow.db`` no later
command could open ("table budget_policies already exists", found by bench/kill_soak.py)."""

from __future__ import annotations

import contextlib
import os
import signal
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

import pytest
from mlflow.tracking import MlflowClient

from ablate.tracking.store import _build_empty_store
from ablate.tracking.tracker import Tracker
from ablate.workdir import Workdir

pytestmark = pytest.mark.subprocess

ROOT = Path(__file__).resolve().parents[3]
BUILD = "from ablate.tracking.tracker import Tracker; from ablate.workdir import Workdir; "


def _build_in_a_child(wd: Path, cache: Path, watch: str) -> None:
    """Start building ``wd``'s store in a child (machine cache ``cache``) and SIGKILL it as
    soon as a file matching ``watch`` (a path glob) exists: mid-build."""
    child = subprocess.Popen(
        [sys.executable, "-c", f"{BUILD}Tracker(Workdir.resolve({str(wd)!r}))"], cwd=ROOT,
        env={**os.environ, "PYTHONPATH": str(ROOT), "ABLATE_CACHE_DIR": str(cache)},
    )  # fmt: skip
    try:
        while child.poll() is None and not list(Path("/").glob(watch.lstrip("/"))):
            time.sleep(0.01)  # the tables are being built now
        assert child.poll() is None, "the store was built before it could be interrupted"
        os.kill(child.pid, signal.SIGKILL)
    finally:
        child.wait(timeout=60)


def _usable(workdir: Workdir) -> None:
    assert not list(workdir.root.glob(".mlflow.db.creating-*"))
    exp = MlflowClient(workdir.tracking_uri).create_experiment("after-the-kill")
    assert MlflowClient(workdir.tracking_uri).get_experiment(exp).name == "after-the-kill"


def test_a_store_killed_while_it_is_built_leaves_nothing_half_made(
    tmp_path: Path, monkeypatch
) -> None:
    """Where no machine cache can be written, each store is built by MLflow itself."""
    wd = tmp_path / "wd"
    blocked = tmp_path / "not-a-directory"
    blocked.write_text("")  # the cache directory would be under a file: it cannot be made
    _build_in_a_child(wd, blocked, f"{wd}/.mlflow.db.creating-*")
    assert not (wd / "mlflow.db").exists()  # not there at all, rather than half made

    monkeypatch.setenv("ABLATE_CACHE_DIR", str(blocked))
    workdir = Workdir.resolve(wd)
    Tracker(workdir)  # the next command builds it whole, removing the killed one's leftover
    _usable(workdir)


def test_killed_while_the_machine_s_empty_store_is_built(tmp_path: Path, monkeypatch) -> None:
    """The first store on a machine builds the empty store all later ones copy: killed
    meanwhile, neither is left half made, and the next command builds both."""
    wd, cache = tmp_path / "wd", tmp_path / "cache"
    _build_in_a_child(wd, cache, f"{cache}/ablate/.mlflow-empty-store-*")
    assert not (wd / "mlflow.db").exists()
    assert not list((cache / "ablate").glob("mlflow-empty-store-*.db"))

    monkeypatch.setenv("ABLATE_CACHE_DIR", str(cache))
    workdir = Workdir.resolve(wd)
    Tracker(workdir)
    _usable(workdir)
    assert len(list((cache / "ablate").glob("mlflow-empty-store-*.db"))) == 1


def _contents(db: Path) -> tuple[list, dict]:
    """(schema, rows of every table). Each object's SQL is compared as a set of clauses:
    MLflow's own builds order a table's constraints differently from one build to the next."""
    with contextlib.closing(sqlite3.connect(db)) as c:
        schema = sorted(
            (kind, name, sorted(x.strip().rstrip(",") for x in (sql or "").splitlines()))
            for kind, name, sql in c.execute("SELECT type, name, sql FROM sqlite_master")
        )
        tables = [name for kind, name, _ in schema if kind == "table"]
        return schema, {t: c.execute(f"SELECT * FROM {t}").fetchall() for t in tables}


def test_a_copied_store_is_the_store_mlflow_builds(tmp_path: Path, monkeypatch) -> None:
    monkeypatch.setenv("ABLATE_CACHE_DIR", str(tmp_path / "cache"))
    built, copied = tmp_path / "built", tmp_path / "copied"
    built.mkdir()
    _build_empty_store(built / "mlflow.db", built / "artifacts")  # MLflow's own creation
    first = Workdir.resolve(tmp_path / "first")
    Tracker(first)  # builds the machine's empty store, then copies it
    Tracker(Workdir.resolve(copied))  # a copy only
    (template,) = (tmp_path / "cache" / "ablate").glob("mlflow-empty-store-*.db")

    schema, rows = _contents(built / "mlflow.db")
    for db, root in ((copied / "mlflow.db", copied), (first.root / "mlflow.db", first.root)):
        other_schema, other_rows = _contents(db)
        assert other_schema == schema  # every table, index and trigger of this MLflow
        ((_, name, location, stage, created, updated, *rest),) = other_rows.pop("experiments")
        ((_, name0, location0, stage0, created0, _, *rest0),) = rows["experiments"]
        assert (name, stage, rest) == (name0, stage0, rest0)
        assert location == str(root / "artifacts" / "0") and location0.startswith(str(built))
        assert created == updated and created >= created0  # its own creation time
        assert other_rows == {k: v for k, v in rows.items() if k != "experiments"}

    client = MlflowClient(Workdir.resolve(copied).tracking_uri)
    run = client.create_run("0")  # a run of the Default experiment logs beside its store
    client.log_text(run.info.run_id, "logged", "note.txt")
    stored = Path(client.get_run(run.info.run_id).info.artifact_uri.removeprefix("file://"))
    assert stored.is_relative_to(copied / "artifacts" / "0")
    assert (stored / "note.txt").read_text() == "logged" and template.stat().st_size > 0
