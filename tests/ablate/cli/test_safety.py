"""Read-only status, and fallbacks that say what happened instead of staying silent."""

from __future__ import annotations

import logging
import os
from pathlib import Path

import yaml
from mlflow.tracking import MlflowClient
from typer.testing import CliRunner

from ablate.cli import app
from ablate.execution.scheduler import study_lock, study_locked
from ablate.report.categories import DEFAULT_CATEGORY, resolve_categories
from ablate.tracking.studies import SpecHints, read_spec_hints
from ablate.workdir import Workdir
from tests.ablate.cli.test_bad_input import FAKE

runner = CliRunner()


def test_status_never_touches_the_study_lock(fake_benchmark, tmp_path: Path) -> None:
    spec = tmp_path / "s.yaml"
    spec.write_text(yaml.safe_dump(FAKE))
    wd = Workdir.resolve(tmp_path / "wd")
    MlflowClient(wd.tracking_uri).search_experiments()  # an (empty) store: status reads it
    assert not study_locked(wd, "bad") and not (wd.root / "locks").exists()

    with study_lock(wd, "bad"):  # a driver runs the study
        lock = wd.root / "locks" / "bad.lock"
        assert lock.read_text() == str(os.getpid())
        lock.write_text("12345")  # as if written by another driver
        before = lock.stat().st_mtime_ns
        assert study_locked(wd, "bad")
        result = runner.invoke(app, ["status", str(spec), "--workdir", str(wd.root), "--json"])
        assert result.exit_code == 0, result.output
        assert lock.read_text() == "12345" and lock.stat().st_mtime_ns == before
    # Released: a stale lock file (driver gone) is read, never rewritten with status's pid.
    result = runner.invoke(app, ["status", str(spec), "--workdir", str(wd.root), "--json"])
    assert result.exit_code == 0, result.output
    assert lock.read_text() == "12345" and lock.stat().st_mtime_ns == before
    assert not study_locked(wd, "bad")


def test_a_spec_that_does_not_load_is_reported_not_ignored(
    fake_benchmark, tmp_path: Path, caplog
) -> None:
    spec = tmp_path / "s.yaml"
    spec.write_text(yaml.safe_dump({**FAKE, "train": {"epochs": 0}}))
    with caplog.at_level(logging.WARNING, logger="ablate.report"):
        hints = read_spec_hints(spec)
    assert hints == SpecHints("bad", path=str(spec))  # no rule, order or digest from it
    assert "does not load" in caplog.text and "train.epochs" in caplog.text


def test_category_fallbacks_are_announced(caplog) -> None:
    with caplog.at_level(logging.WARNING, logger="ablate.categories"):
        mapping = resolve_categories(["t1"], "zarr")  # the adapter needs a path: cannot list
    assert mapping == {"t1": DEFAULT_CATEGORY}
    assert "benchmark 'zarr' cannot list its task categories" in caplog.text
    caplog.clear()
    with caplog.at_level(logging.WARNING, logger="ablate.categories"):
        mapping = resolve_categories(["reach-v3", "mystery"], "metaworld")
    assert mapping["mystery"] == DEFAULT_CATEGORY and mapping["reach-v3"] != DEFAULT_CATEGORY
    assert "mystery" in caplog.text
