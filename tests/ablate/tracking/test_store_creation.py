"""A work directory's sqlite store exists whole or not at all (tracking/store.py): a driver
SIGKILLed while MLflow builds a fresh store's tables used to leave an ``mlflow.db`` no later
command could open ("table budget_policies already exists", found by bench/kill_soak.py)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from mlflow.tracking import MlflowClient

from ablate.tracking.tracker import Tracker
from ablate.workdir import Workdir

pytestmark = pytest.mark.subprocess

ROOT = Path(__file__).resolve().parents[3]
BUILD = "from ablate.tracking.tracker import Tracker; from ablate.workdir import Workdir; "


def test_a_store_killed_while_it_is_built_leaves_nothing_half_made(tmp_path: Path) -> None:
    wd = tmp_path / "wd"
    child = subprocess.Popen(
        [sys.executable, "-c", f"{BUILD}Tracker(Workdir.resolve({str(wd)!r}))"], cwd=ROOT,
        env={**os.environ, "PYTHONPATH": str(ROOT)},
    )  # fmt: skip
    try:
        while child.poll() is None and not list(wd.glob(".mlflow.db.creating-*")):
            time.sleep(0.01)  # the tables are being built now
        assert child.poll() is None, "the store was built before it could be interrupted"
        os.kill(child.pid, signal.SIGKILL)
    finally:
        child.wait(timeout=60)
    assert not (wd / "mlflow.db").exists()  # not there at all, rather than half made

    workdir = Workdir.resolve(wd)
    Tracker(workdir)  # the next command builds it whole, removing the killed one's leftover
    assert not list(wd.glob(".mlflow.db.creating-*"))
    exp = MlflowClient(workdir.tracking_uri).create_experiment("after-the-kill")
    assert MlflowClient(workdir.tracking_uri).get_experiment(exp).name == "after-the-kill"
