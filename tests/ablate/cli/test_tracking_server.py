"""A team's tracking store: a real `mlflow server` on loopback (sqlite backend, proxied artifacts).

One server per module. The study runs against it with ``--tracking-uri``, its driver (joined
to the suite's Ray by address, as a team's driver joins its cluster) is SIGKILLed mid-run and
the restarted driver (``$MLFLOW_TRACKING_URI`` this time) resumes from the checkpoints; the final checkpoints and the report's figures reach the server's artifact store
through the server (nothing lands in the work directory's store), and the report reads it.
A URI where no tracking server answers is one line naming it, exit 2.
"""

from __future__ import annotations

import http.server
import os
import signal
import threading
from collections.abc import Iterator
from pathlib import Path

import pytest
from mlflow.tracking import MlflowClient
from typer.testing import CliRunner

from ablate import vocab
from ablate.cli import app
from tests.ablate.cli.test_cli import _ablate, _wait_unlocked, wait_for_checkpoint
from tests.ablate.conftest import tiny_study
from tests.ablate.tracking._stores import free_port as _free_port
from tests.ablate.tracking._stores import mlflow_server as served

pytestmark = [pytest.mark.ray, pytest.mark.sim, pytest.mark.subprocess, pytest.mark.server]

runner = CliRunner()


@pytest.fixture(scope="module")
def mlflow_server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[str, Path]]:
    """(URI, artifacts destination) of a tracking server over sqlite serving artifacts itself."""
    root = tmp_path_factory.mktemp("mlflow-server")
    with served(f"sqlite:///{root / 'mlflow.db'}", root) as uri:
        yield uri, root / "artifacts"


def _one_line_error(result, uri: str, expected: str) -> None:
    text = result.output  # stdout and stderr together
    assert result.exit_code == 2, text
    assert expected in text and uri in text and "Traceback" not in text
    assert len(text.strip().splitlines()) == 1, text


def test_an_unreachable_tracking_uri_is_one_line(tmp_path: Path, monkeypatch) -> None:
    uri = f"http://127.0.0.1:{_free_port()}"  # nothing listens there
    wd = str(tmp_path / "wd")
    result = runner.invoke(app, ["status", "--workdir", wd, "--tracking-uri", uri])
    _one_line_error(result, uri, "cannot reach the MLflow tracking server at")
    monkeypatch.setenv("MLFLOW_TRACKING_URI", uri)
    result = runner.invoke(app, ["report", "s", "--workdir", wd])
    _one_line_error(result, uri, "cannot reach the MLflow tracking server at")
    assert not (tmp_path / "wd").exists()  # checked before anything is written


def test_a_web_server_that_is_not_mlflow_is_refused(tmp_path: Path) -> None:
    class _NotFound(http.server.BaseHTTPRequestHandler):
        def do_GET(self) -> None:
            self.send_error(404)

        def log_message(self, *args) -> None:
            pass

    httpd = http.server.HTTPServer(("127.0.0.1", 0), _NotFound)
    threading.Thread(target=httpd.serve_forever, daemon=True).start()
    uri = f"http://127.0.0.1:{httpd.server_port}"
    try:
        result = runner.invoke(app, ["status", "--workdir", str(tmp_path), "--tracking-uri", uri])
    finally:
        httpd.shutdown()
    _one_line_error(result, uri, "is not an MLflow tracking server (GET /health: HTTP 404)")


@pytest.mark.slow
def test_study_report_and_resume_after_sigkill_against_a_tracking_server(
    mlflow_server, write_yaml, workdir, tmp_path: Path, monkeypatch, ray_address
) -> None:
    uri, artifacts = mlflow_server
    raw = tiny_study(name="served", seeds=[0])
    raw["train"]["epochs"] = 8
    raw["eval"]["every_epochs"] = 2
    spec = write_yaml("s.yaml", raw)
    args = ["run", str(spec), "--workdir", str(workdir.root), "--max-parallel", "2",
            "--address", ray_address]  # fmt: skip
    driver = _ablate(*args, "--tracking-uri", uri, "--no-progress")
    runs = workdir.root / "runs"
    try:
        interrupted = wait_for_checkpoint(driver, runs, timeout=300)
        os.kill(driver.pid, signal.SIGKILL)  # the driver only; Ray reaps its job's workers
    finally:
        driver.wait()
    _wait_unlocked([p for p in runs.iterdir() if (p / ".lock").exists()])
    client = MlflowClient(uri)
    exp = client.get_experiment_by_name("served")
    assert exp is not None and exp.artifact_location.startswith("mlflow-artifacts:")
    assert any(r.info.status == "RUNNING" for r in client.search_runs([exp.experiment_id]))

    monkeypatch.setenv("MLFLOW_TRACKING_URI", uri)  # the environment's URI, this time
    restarted = _ablate(*args, "--no-progress")
    output = restarted.communicate(timeout=600)[0]
    assert restarted.returncode == 0, output
    assert "marked KILLED" in output
    assert "View run" not in output  # MLflow's per-run links stay out of ablate's output

    children = client.search_runs(
        [exp.experiment_id], f"tags.`{vocab.TAG_KIND}` = '{vocab.KIND_RUN}'"
    )
    assert sorted(c.data.tags[vocab.TAG_VARIANT] for c in children) == ["dp3", "ours"]
    assert {c.info.status for c in client.search_runs([exp.experiment_id])} == {"FINISHED"}
    resumed = [c for c in children if c.data.tags[vocab.TAG_RUN_KEY] in interrupted]
    assert resumed and all(int(c.data.tags[vocab.TAG_RESUMED_FROM]) >= 2 for c in resumed)
    for child in children:  # one complete history through the server: every step once
        loss = [m.step for m in client.get_metric_history(child.info.run_id, "loss")]
        assert sorted(loss) == list(range(1, 9))
        # The final checkpoint went through the server into its artifacts destination.
        (ckpt,) = client.list_artifacts(child.info.run_id, vocab.ARTIFACT_CHECKPOINT_DIR)
        stored = list(artifacts.rglob(f"{child.info.run_id}/artifacts/{ckpt.path}"))
        assert len(stored) == 1 and stored[0].stat().st_size == ckpt.file_size > 0
    # Nothing went to the work directory's own store.
    assert not (workdir.root / "mlflow.db").exists()
    assert not (workdir.root / "artifacts").exists()

    out = tmp_path / "report"
    report = _ablate("report", "served", "--workdir", str(workdir.root), "--figure",
                     "--out", str(out))  # fmt: skip
    output = report.communicate(timeout=300)[0]
    assert report.returncode == 0, output
    assert (out / "ablation.png").is_file()
    (parent,) = client.search_runs(
        [exp.experiment_id], f"tags.`{vocab.TAG_KIND}` = '{vocab.KIND_STUDY}'"
    )
    logged = {Path(a.path).name for a in client.list_artifacts(parent.info.run_id, "report")}
    assert "ablation.png" in logged
    assert list(artifacts.rglob(f"{parent.info.run_id}/artifacts/report/ablation.png"))

    status = runner.invoke(app, ["status", "--workdir", str(workdir.root), "--json"])
    assert status.exit_code == 0 and '"finished": 2' in status.stdout
    ui = runner.invoke(app, ["ui", "served", "--workdir", str(workdir.root)])
    assert ui.exit_code == 0 and f"MLflow UI of the tracking server: {uri}" in ui.output
    assert f"{uri}/#/compare-runs?runs=" in ui.output
