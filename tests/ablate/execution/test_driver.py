"""The driver as a user meets it: a second driver on a busy study, and Ctrl-C (subprocesses)."""

from __future__ import annotations

import contextlib
import os
import signal

import pytest
from mlflow.tracking import MlflowClient

from ablate import vocab
from tests.ablate.cli.test_cli import _ablate, wait_for_checkpoint
from tests.ablate.conftest import tiny_study

pytestmark = [pytest.mark.ray, pytest.mark.sim, pytest.mark.subprocess]


@pytest.mark.slow
def test_second_driver_is_refused_and_ctrl_c_marks_runs_killed(write_yaml, workdir) -> None:
    raw = tiny_study(name="interrupted", seeds=[0])
    # Far longer than the test: the second driver may take a minute to start on a loaded CI
    # machine, and the first must still be training when Ctrl-C arrives.
    raw["train"]["epochs"] = 20_000
    spec = write_yaml("i.yaml", raw)
    args = ["run", str(spec), "--workdir", str(workdir.root), "--max-parallel", "2"]
    # Its runs train until Ctrl-C only so that the second driver meets a busy study: at a low
    # priority, they leave the cores to that driver and to the tests running beside this one.
    driver = _ablate(*args, "--no-progress", nice=10)
    try:
        wait_for_checkpoint(driver, workdir.root / "runs")
        # A second driver on the same study and work directory is a clean user error.
        second = _ablate(*args, "--no-progress")
        # Generous: on a loaded CI machine with a fresh venv (no bytecode yet) the second driver
        # needs minutes to import torch, Ray and MLflow before it meets the lock.
        out = second.communicate(timeout=600)[0]
        assert second.returncode == 2, out
        assert "being run by another ablate process" in out and "Traceback" not in out
        # Ctrl-C (SIGINT to the driver, as a terminal sends it): exit 130, runs KILLED.
        os.kill(driver.pid, signal.SIGINT)
        out = driver.communicate(timeout=300)[0]
        assert driver.returncode == 130, out
        assert "interrupted; run `ablate run` again to resume" in out
    finally:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(driver.pid, signal.SIGKILL)
    client = MlflowClient(workdir.tracking_uri)
    exp = client.get_experiment_by_name("interrupted")
    children = client.search_runs(
        [exp.experiment_id], f"tags.`{vocab.TAG_KIND}` = '{vocab.KIND_RUN}'"
    )
    assert children and {c.info.status for c in children} == {"KILLED"}
    assert all(c.data.tags.get(vocab.TAG_ERROR) == "interrupted" for c in children)
