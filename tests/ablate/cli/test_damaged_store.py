"""A damaged or empty mlflow.db: one line naming the file and what to do, never a traceback;
an empty one is never written by a reader, and `ablate run` says it replaces it."""

from __future__ import annotations

import json
import logging
import sqlite3
from pathlib import Path

import pytest
from typer.testing import CliRunner

from ablate.cli import app
from ablate.plan.runs import plan
from ablate.spec.loading import load_spec
from ablate.tracking.store import create_sqlite_store_atomically
from ablate.workdir import Workdir
from tests.ablate._study_store import write_planned
from tests.ablate.conftest import tiny_study

runner = CliRunner()


def _truncate(db: Path) -> None:
    db.write_bytes(db.read_bytes()[: db.stat().st_size // 2])


def _bad_header(db: Path) -> None:
    data = bytearray(db.read_bytes())
    data[:16] = b"not sqlite at al"
    db.write_bytes(bytes(data))


def _malformed_page(db: Path) -> None:
    """A page in the middle overwritten: the header is sound, queries meet the damage."""
    with sqlite3.connect(db) as con:
        page = con.execute("PRAGMA page_size").fetchone()[0]
        pages = con.execute("PRAGMA page_count").fetchone()[0]
    data = bytearray(db.read_bytes())
    for p in range(1, pages):  # every page but the first (schema page 1 stays readable)
        data[p * page : p * page + 16] = b"\xff" * 16
    db.write_bytes(bytes(data))


@pytest.fixture
def stored(write_yaml, tmp_path):
    spec_path = write_yaml("s.yaml", tiny_study(name="hurt", seeds=[0]))
    spec = load_spec(spec_path)
    wd = Workdir.resolve(tmp_path / "wd")
    write_planned(wd, spec, plan(spec), success=1.0)
    return wd, spec_path


COMMANDS = (
    ["status"],
    ["status", "hurt"],
    ["plan", "SPEC"],
    ["report", "SPEC", "--out", "OUT"],
    ["gc", "--dry-run"],
    ["export", "SPEC", "--out", "OUT"],
)


def _run(args: list[str], wd: Workdir, spec: Path, tmp: Path):
    args = [str(spec) if a == "SPEC" else str(tmp / "out") if a == "OUT" else a for a in args]
    return runner.invoke(app, [*args, "--workdir", str(wd.root)])


@pytest.mark.parametrize("damage", [_truncate, _bad_header, _malformed_page])
def test_a_damaged_store_is_one_line_naming_the_file(stored, tmp_path, damage) -> None:
    wd, spec = stored
    db = wd.root / "mlflow.db"
    damage(db)
    for args in [*COMMANDS, ["run", "SPEC"]]:  # run: refused before Ray or training start
        result = _run(args, wd, spec, tmp_path)
        text = result.output + (result.stderr or "")
        assert result.exit_code == 2, (args, text)
        assert "Traceback" not in text and len(text.strip().splitlines()) <= 3, (args, text)
        assert str(db) in text and "the tracking store is damaged" in text, (args, text)
        assert "ablate import" in text, (args, text)


def test_an_empty_store_is_read_as_none_and_never_written(stored, tmp_path, caplog) -> None:
    wd, spec = stored
    db = wd.root / "mlflow.db"
    db.write_bytes(b"")
    with caplog.at_level(logging.WARNING, logger="ablate.workdir"):
        result = runner.invoke(app, ["status", "--workdir", str(wd.root), "--json"])
    assert result.exit_code == 0 and json.loads(result.stdout) == []
    assert "is an empty file (0 bytes), not a tracking store" in caplog.text  # stderr, once
    for args in COMMANDS[2:]:
        _run(args, wd, spec, tmp_path)
    assert db.stat().st_size == 0  # no reader made a schema in it
    # The writer says it replaces it, and makes a whole store in its place.
    with caplog.at_level(logging.WARNING, logger="ablate.tracking.store"):
        create_sqlite_store_atomically(wd.tracking_uri)
    assert "was an empty file (0 bytes)" in caplog.text and "replaced by a new store" in caplog.text
    with sqlite3.connect(db) as con:
        assert con.execute("SELECT count(*) FROM experiments").fetchone()[0] == 1
