"""The command line: thin wrappers, clean errors, and a driver killed mid-study (subprocess)."""

from __future__ import annotations

import contextlib
import fcntl
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from mlflow.tracking import MlflowClient
from typer.testing import CliRunner

from ablate import vocab
from ablate.cli import app
from tests.ablate.conftest import tiny_study

pytestmark = [pytest.mark.ray, pytest.mark.sim, pytest.mark.subprocess]

ROOT = Path(__file__).resolve().parents[3]
runner = CliRunner()


def test_help_lists_every_command() -> None:
    result = runner.invoke(app, ["--help"])
    assert result.exit_code == 0
    for command in ("run", "plan", "status", "ui", "report", "import-results"):
        assert command in result.output


def test_plan_json_before_anything_ran(write_yaml, tmp_path: Path) -> None:
    spec = write_yaml("s.yaml", tiny_study())
    result = runner.invoke(app, ["plan", str(spec), "--workdir", str(tmp_path / "wd"), "--json"])
    assert result.exit_code == 0, result.output
    rows = json.loads(result.stdout)
    assert len(rows) == 4
    assert all(
        set(r) == {"variant", "axis", "task", "seed", "params", "run_key", "status"} for r in rows
    )
    assert {r["status"] for r in rows} == {"pending"}
    assert not (tmp_path / "wd").exists()  # planning creates no store, not even the folder
    table = runner.invoke(
        app, ["plan", str(spec), "--workdir", str(tmp_path / "wd"), "--set", "seeds=[3]"]
    )
    assert table.exit_code == 0 and "drawer-open-v3" in table.output and "pending" in table.output


def test_bad_spec_exits_2_with_a_message_not_a_traceback(write_yaml, tmp_path: Path) -> None:
    raw = tiny_study()
    raw["variants"][1]["diff"] = {"policy": {"trend": {"ofsets": [5]}}}
    spec = write_yaml("bad.yaml", raw)
    for command in ("plan", "run", "status"):
        result = runner.invoke(app, [command, str(spec), "--workdir", str(tmp_path / "wd")])
        assert result.exit_code == 2, result.output
        text = result.output + (result.stderr or "")
        assert "bad.yaml" in text and "variants[1].diff.policy.trend.ofsets" in text
        assert "unknown key" in text and "Traceback" not in text
    result = runner.invoke(app, ["plan", str(spec), "--set", "nonsense"])
    assert result.exit_code == 2 and "KEY.PATH=VALUE" in result.output + (result.stderr or "")


def test_status_without_a_store_and_ui_command(tmp_path: Path, monkeypatch) -> None:
    result = runner.invoke(app, ["status", "--workdir", str(tmp_path / "wd"), "--json"])
    assert result.exit_code == 0 and json.loads(result.stdout) == []
    seen: list[tuple[list[str], dict[str, str]]] = []
    monkeypatch.setattr("ablate.cli.ui_command._exec", lambda cmd, env: seen.append((cmd, env)))
    result = runner.invoke(app, ["ui", "--workdir", str(tmp_path / "wd"), "--port", "5123"])
    assert result.exit_code == 0
    ((cmd, env),) = seen
    assert cmd[1:4] == ["-m", "mlflow", "ui"]
    # The store's URI travels in the environment, never in argv (a password would show in ps).
    assert env["MLFLOW_BACKEND_STORE_URI"] == f"sqlite:///{tmp_path / 'wd' / 'mlflow.db'}"
    assert "--backend-store-uri" not in cmd
    assert cmd[cmd.index("--host") + 1] == "127.0.0.1" and "5123" in cmd


def _default_sigint() -> None:
    # A suite started as a background job inherits SIGINT ignored (POSIX shells do that), and
    # an ignored signal survives exec: the driver must see Ctrl-C as a terminal would send it.
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def _ablate(*args: str, nice: int = 0, **kwargs) -> subprocess.Popen:
    """``ablate *args`` in a session of its own; ``nice``: a lower CPU priority for it and its
    Ray (a driver kept busy only so that something else can meet it then yields the cores)."""

    def setup() -> None:
        _default_sigint()
        os.nice(nice)

    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    return subprocess.Popen(
        [sys.executable, "-m", "ablate.cli", *args], cwd=ROOT, env=env, text=True,
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, start_new_session=True,
        preexec_fn=setup, **kwargs,
    )  # fmt: skip


def wait_for_checkpoint(driver: subprocess.Popen, runs: Path, timeout: float = 180) -> set[str]:
    """Until some run of the driver has written a checkpoint; the run keys that have one."""
    deadline = time.time() + timeout
    while not list(runs.glob("*/latest.ckpt")):
        assert driver.poll() is None, driver.communicate()[0]
        assert time.time() < deadline, "no checkpoint appeared"
        time.sleep(0.05)
    return {p.parent.name for p in runs.glob("*/latest.ckpt")}


def _wait_unlocked(run_dirs: list[Path], timeout: float = 60) -> None:
    """Until no old worker holds a run directory (Ray reaps them after the driver dies)."""
    deadline = time.time() + timeout
    for d in run_dirs:
        with (d / ".lock").open("a") as f:
            while True:
                try:
                    fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
                    fcntl.flock(f, fcntl.LOCK_UN)
                    break
                except BlockingIOError:
                    assert time.time() < deadline, f"{d} still locked"
                    time.sleep(0.2)


@pytest.mark.slow
def test_driver_killed_mid_study_resumes_from_checkpoints(write_yaml, workdir) -> None:
    raw = tiny_study(name="killed", seeds=[0])
    raw["train"]["epochs"] = 8
    raw["eval"]["every_epochs"] = 2
    spec = write_yaml("k.yaml", raw)
    args = [
        "run",
        str(spec),
        "--workdir",
        str(workdir.root),
        "--max-parallel",
        "2",
        "--no-progress",
    ]
    driver = _ablate(*args)
    runs = workdir.root / "runs"
    try:
        interrupted = wait_for_checkpoint(driver, runs)
        os.kill(driver.pid, signal.SIGKILL)  # the driver only; Ray reaps its own workers
        driver.wait()
    finally:
        time.sleep(2)
        # Ray's per-node agents started by that driver outlive it: clean them up.
        with contextlib.suppress(ProcessLookupError):
            os.killpg(driver.pid, signal.SIGKILL)
    _wait_unlocked([p for p in runs.iterdir() if (p / ".lock").exists()])
    client = MlflowClient(workdir.tracking_uri)
    exp = client.get_experiment_by_name("killed")
    assert any(r.info.status == "RUNNING" for r in client.search_runs([exp.experiment_id]))

    restarted = _ablate(*args)
    output = restarted.communicate(timeout=300)[0]
    assert restarted.returncode == 0, output
    assert "marked KILLED" in output

    children = client.search_runs(
        [exp.experiment_id], f"tags.`{vocab.TAG_KIND}` = '{vocab.KIND_RUN}'"
    )
    assert sorted(c.data.tags[vocab.TAG_VARIANT] for c in children) == [
        "dp3",
        "ours",
    ]  # no duplicates
    assert {c.info.status for c in client.search_runs([exp.experiment_id])} == {"FINISHED"}
    resumed = [c for c in children if c.data.tags[vocab.TAG_RUN_KEY] in interrupted]
    assert resumed
    for child in resumed:
        assert int(child.data.tags[vocab.TAG_RESUMED_FROM]) >= 2
        # Finished after a resume: no error left on it, both launches counted, and its time
        # is both attempts' (the killed one's up to its last journaled event).
        tags = child.data.tags
        assert (
            vocab.TAG_ERROR not in tags
            and tags[vocab.TAG_PREVIOUS_ERROR] == "driver stopped while running"
        )
        assert tags[vocab.TAG_ATTEMPTS] == "2"
        per_attempt = client.get_metric_history(child.info.run_id, vocab.METRIC_ATTEMPT_SECONDS)
        assert sorted(m.step for m in per_attempt) == [1, 2] and all(
            m.value > 0 for m in per_attempt
        )
        total = child.data.metrics[vocab.METRIC_RUN_SECONDS]
        assert abs(total - sum(m.value for m in per_attempt)) < 1e-6
    for child in children:  # one complete history: every step exactly once
        loss = [m.step for m in client.get_metric_history(child.info.run_id, "loss")]
        assert sorted(loss) == list(range(1, 9))
        success = client.get_metric_history(child.info.run_id, "eval/success/drawer-open-v3")
        assert sorted(m.step for m in success) == [2, 4, 6, 8]
    # And a third invocation has nothing left to do: it says so without importing MLflow or
    # Ray (the store's sqlite file answers, ablate.tracking.snapshot).
    code = (
        "import sys\n"
        "from typer.testing import CliRunner\n"
        "from ablate.cli import app\n"
        f"result = CliRunner().invoke(app, {args!r})\n"
        "print(result.exit_code, result.output)\n"
        "print(sorted(m for m in ('ray', 'mlflow', 'sqlalchemy') if m in sys.modules))\n"
    )
    final = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True)
    assert final.returncode == 0, final.stderr
    assert final.stdout.startswith("0 ") and "0 trained, 2 cached, 0 failed" in final.stdout
    assert final.stdout.strip().splitlines()[-1] == "[]", final.stdout


def test_help_imports_nothing_heavy() -> None:
    """`ablate --help` (and registering every command) imports no ML or tracking stack: a
    behaviour test of the lazy imports, in a fresh interpreter."""
    code = (
        "import sys\n"
        "from typer.testing import CliRunner\n"
        "from ablate.cli import app\n"
        "assert CliRunner().invoke(app, ['--help']).exit_code == 0\n"
        "heavy = ('torch', 'ray', 'mlflow', 'metaworld', 'mujoco', 'diffusers', 'pandas')\n"
        "print(sorted(m for m in heavy if m in sys.modules))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "[]"


def test_plan_on_a_fresh_work_directory_imports_no_tracking_or_simulator(tmp_path: Path) -> None:
    """`ablate plan` before anything ran needs no store: no MLflow, Ray or simulator import."""
    args = ["plan", str(ROOT / "specs" / "quickstart.yaml"), "--workdir", str(tmp_path / "wd")]
    code = (
        "import sys\n"
        "from typer.testing import CliRunner\n"
        "from ablate.cli import app\n"
        f"result = CliRunner().invoke(app, {args!r})\n"
        "assert result.exit_code == 0, result.output\n"
        "heavy = ('ray', 'mlflow', 'sqlalchemy', 'metaworld', 'mujoco')\n"
        "print(sorted(m for m in heavy if m in sys.modules))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip().splitlines()[-1] == "[]", out.stdout
