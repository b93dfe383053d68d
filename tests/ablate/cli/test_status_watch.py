"""`ablate status STUDY --json | --watch`: a study followed from another shell, read-only.

The study is written by the real tracker as a driver writes it: one run finished, one in
progress at epoch 2 of 4, the study's lease held by this process. ``--json`` gives each run's
state, epoch, loss, success and time left, and the study's estimated finish; ``--watch`` in a
pseudo-terminal draws the same view, redraws it, and exits once the study is done.
"""

from __future__ import annotations

import json
import os
import pty
import re
import select
import subprocess
import sys
import textwrap
import time
from contextlib import ExitStack
from pathlib import Path

import pytest
from typer.testing import CliRunner

from ablate.cli import app
from ablate.plan.runs import plan
from ablate.spec.loading import load_spec
from ablate.tracking.tracker import Tracker
from ablate.workdir import Workdir
from tests.ablate.conftest import fake_study

pytestmark = [pytest.mark.subprocess]

ROOT = Path(__file__).resolve().parents[3]
runner = CliRunner()
ANSI = re.compile(r"\x1b\[[0-9;?]*[A-Za-z]")
# The CLI in another process, with the test-only "fake" benchmark registered first.
LAUNCHER = textwrap.dedent(
    """
    from core_policy.envs import register_benchmark
    from tests.ablate.conftest import _FakeBenchmark
    register_benchmark("fake", _FakeBenchmark)
    from ablate.cli import app
    app()
    """
)


def _epochs(tracker: Tracker, run_id: str, epochs: range) -> None:
    for epoch in epochs:
        tracker.log_metrics(run_id, {"loss": 1.0 / epoch}, epoch)
        if epoch % 2 == 0:
            tracker.log_eval(run_id, epoch, {"reach-v3": 0.25 * epoch}, {"reach-v3": 4})


def _read_until(fd: int, proc: subprocess.Popen, needle: str | None, seen: list[str]) -> str:
    """Terminal output (ANSI codes removed) until ``needle`` shows (None: until the process
    closes its terminal)."""
    deadline = time.monotonic() + 120
    while needle is None or needle not in "".join(seen):
        assert time.monotonic() < deadline, "".join(seen)[-2000:]
        ready, _, _ = select.select([fd], [], [], 0.5)
        if ready:
            try:
                chunk = os.read(fd, 65536).decode(errors="replace")
            except OSError:  # the process closed its terminal
                break
            if not chunk:
                break
            seen.append(ANSI.sub("", chunk))
        elif proc.poll() is not None:
            break
    return "".join(seen)


def test_status_json_and_watch_follow_a_running_study(
    fake_benchmark, write_yaml, tmp_path: Path
) -> None:
    spec_path = write_yaml("s.yaml", fake_study(name="followed", tasks=["reach-v3"], seeds=[0]))
    spec = load_spec(spec_path)
    done_run, live_run = plan(spec)
    wd = Workdir.resolve(tmp_path / "wd")
    tracker = Tracker(wd)
    status = ["status", str(spec_path), "--workdir", str(wd.root)]
    with ExitStack() as driving:
        driving.enter_context(tracker.hold(spec.name))  # this process is the study's driver
        exp_id, parent_id = tracker.begin_study(spec)
        first = tracker.start_run(exp_id, parent_id, done_run, None, attempt=1)
        _epochs(tracker, first, range(1, 5))
        tracker.finish_run(first, None, 0)
        second = tracker.start_run(exp_id, parent_id, live_run, None, attempt=1)
        _epochs(tracker, second, range(1, 3))

        result = runner.invoke(app, [*status, "--json"])
        assert result.exit_code == 0, result.output
        view = json.loads(result.stdout)
        assert view["study"] == "followed" and view["state"] == "running"
        assert view["holder"]["pid"] == os.getpid() and view["holder"]["live"]
        finished, running = view["runs"]
        assert (finished["status"], finished["epoch"], finished["epochs"]) == ("finished", 4, 4)
        assert finished["success"] == 1.0 and finished["loss"] == 0.25
        assert (running["status"], running["epoch"], running["epochs"]) == ("running", 2, 4)
        assert running["loss"] == 0.5 and running["success"] == 0.5
        assert running["elapsed_s"] >= 0 and running["eta_s"] is not None
        assert view["estimated_finish"] is not None and view["counts"] == {
            "finished": 1, "running": 1,
        }  # fmt: skip

        launcher = tmp_path / "launch.py"
        launcher.write_text(LAUNCHER)
        master, slave = pty.openpty()
        env = {**os.environ, "PYTHONPATH": str(ROOT), "COLUMNS": "200", "TERM": "xterm"}
        proc = subprocess.Popen(
            [sys.executable, str(launcher), *status, "--watch", "--interval", "0.3"],
            stdin=slave, stdout=slave, stderr=slave, env=env, cwd=ROOT, close_fds=True,
        )  # fmt: skip
        os.close(slave)
        seen: list[str] = []
        try:
            text = _read_until(master, proc, "estimated finish", seen)
            assert "study followed: 1 finished, 1 running" in text, text
            assert "2/4" in text and "4/4" in text and "0.5000" in text, text
            _epochs(tracker, second, range(3, 5))  # the driver goes on, then ends
            tracker.finish_run(second, None, 0)
            tracker.end_study(parent_id, "FINISHED")
            driving.close()  # the driver releases the study
            text = _read_until(master, proc, None, seen)  # it exits by itself: done
            assert proc.wait(timeout=60) == 0, text
            last = text.rsplit("study followed:", 1)[1]
            assert "2 finished" in last and "done" in last, text
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
            os.close(master)

    result = runner.invoke(app, [*status, "--json"])
    assert result.exit_code == 0, result.output
    view = json.loads(result.stdout)
    assert view["state"] == "done" and view["holder"]["released"]
    assert [r["epoch"] for r in view["runs"]] == [4, 4]
