"""No credentials in what ablate publishes (issue 23, item 3), end to end through the CLI.

A study is launched with a database tracking URI and an s3 storage that carry passwords (the
`ablate run` command line the tracker records), the AWS keys live in the environment, and the
report runs with the same URIs in its environment; the passwords appear in no file written (the
report, provenance.json, the store and its artifacts) and no MLflow tag or param. `ablate ui`,
the tracking-server check and storage errors print the URIs redacted.
"""

from __future__ import annotations

import json
import socket
import sys
from pathlib import Path

import pytest
from mlflow.tracking import MlflowClient
from typer.testing import CliRunner

from ablate.cli import app
from tests.ablate._study_store import StudyWriter, store_uri

# Starts no heavy component (MLflow's sqlite store, CliRunner in process); the report test
# takes seconds (a whole `ablate report`), the others are in the fast tier.
pytestmark: list[pytest.MarkDecorator] = []

runner = CliRunner()
PASSWORD = "secretpw"
AWS_SECRET = "secretAwsKey"
DB_URI = f"postgresql://user:{PASSWORD}@127.0.0.1/db"
STORAGE = f"s3://AKIAEXAMPLE:{AWS_SECRET}@bucket/dir"
SECRETS = (PASSWORD, AWS_SECRET)


def _files_holding_secrets(root: Path) -> list[str]:
    return [
        str(p.relative_to(root))
        for p in root.rglob("*")
        if p.is_file() and any(s.encode() in p.read_bytes() for s in SECRETS)
    ]


def _text(result) -> str:
    return result.output + (result.stderr or "")


def test_report_store_and_tags_hold_no_credentials(tmp_path: Path, monkeypatch) -> None:
    root = tmp_path / "wd"
    monkeypatch.delenv("MLFLOW_TRACKING_URI", raising=False)
    # The study was launched with credentials on its command line (recorded as a tag).
    run_argv = ["ablate", "run", "s.yaml", "--tracking-uri", DB_URI, "--storage", STORAGE,
                "--set", f"benchmark.options.url=https://h/x?X-Amz-Signature={PASSWORD}"]  # fmt: skip
    monkeypatch.setattr(sys, "argv", run_argv)
    uri = store_uri(root)
    w = StudyWriter(uri, root, "abl")
    w.parent()
    for variant, rate in (("dp3", 0.4), ("ours", 0.7)):
        w.run(variant, "main", "reach", 0, {"reach": {1: rate, 2: rate}})
    failed = w.run("ours", "main", "push", 0, {"push": {1: 0.5}}, status="RUNNING")
    w.tracker.fail_run(failed, f"cannot reach {DB_URI}: password={PASSWORD} refused")

    # The report runs with the credentials in its environment.
    monkeypatch.setenv("MLFLOW_TRACKING_URI", DB_URI)
    monkeypatch.setenv("RAY_ADDRESS", f"ray://user:{PASSWORD}@head:10001")
    monkeypatch.setenv("ABLATE_STORAGE", STORAGE)
    monkeypatch.setenv("AWS_ACCESS_KEY_ID", "AKIAEXAMPLE")
    monkeypatch.setenv("AWS_SECRET_ACCESS_KEY", AWS_SECRET)
    out = tmp_path / "reports" / "abl"
    args = ["report", "abl", "--workdir", str(root), "--tracking-uri", uri, "--out", str(out)]
    monkeypatch.setattr(sys, "argv", ["ablate", *args])
    result = runner.invoke(app, args)
    assert result.exit_code == 0, _text(result)
    assert not any(s in _text(result) for s in SECRETS)

    provenance = json.loads((out / "provenance.json").read_text())
    assert provenance["environment"]["MLFLOW_TRACKING_URI"] == "postgresql://user:***@127.0.0.1/db"
    assert provenance["environment"]["RAY_ADDRESS"] == "ray://user:***@head:10001"
    run_command = provenance["commands"]["run"]
    assert "--tracking-uri postgresql://user:***@127.0.0.1/db" in run_command
    assert "s3://AKIAEXAMPLE:***@bucket/dir" in run_command and "X-Amz-Signature=***" in run_command
    assert _files_holding_secrets(tmp_path) == []  # report, provenance, mlflow.db, artifacts

    client = MlflowClient(uri)
    runs = client.search_runs([client.get_experiment_by_name("abl").experiment_id])
    assert len(runs) == 4
    for run in runs:
        held = json.dumps([run.data.tags, run.data.params])
        assert not any(s in held for s in SECRETS), run.info.run_name
    (error,) = [r.data.tags["ablate.error"] for r in runs if "ablate.error" in r.data.tags]
    assert error == "cannot reach postgresql://user:***@127.0.0.1/db: password=*** refused"


@pytest.mark.fast
def test_ui_passes_the_store_in_the_environment_and_prints_it_redacted(
    tmp_path: Path, monkeypatch
) -> None:
    seen: list[tuple[list[str], dict[str, str]]] = []
    monkeypatch.setattr("ablate.cli.ui_command._exec", lambda cmd, env: seen.append((cmd, env)))
    args = ["ui", "--workdir", str(tmp_path / "wd"), "--tracking-uri", DB_URI]
    result = runner.invoke(app, args)
    assert result.exit_code == 0, _text(result)
    assert "store postgresql://user:***@127.0.0.1/db" in result.stdout
    ((cmd, env),) = seen
    assert env["MLFLOW_BACKEND_STORE_URI"] == DB_URI  # for mlflow: the real URI, not in argv
    assert not any(PASSWORD in a for a in cmd) and "--backend-store-uri" not in cmd
    assert PASSWORD not in _text(result)


@pytest.mark.fast
def test_an_unreachable_servers_password_is_not_printed(tmp_path: Path) -> None:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    server = f"http://user:{PASSWORD}@127.0.0.1:{port}"
    result = runner.invoke(app, ["status", "--workdir", str(tmp_path), "--tracking-uri", server])
    assert result.exit_code == 2, _text(result)
    assert f"cannot reach the MLflow tracking server at http://user:***@127.0.0.1:{port}" in (
        result.stderr
    )
    assert PASSWORD not in _text(result)


@pytest.mark.fast
def test_a_storage_error_names_the_storage_redacted(
    fake_benchmark, write_yaml, tmp_path: Path, monkeypatch
) -> None:
    from tests.ablate.cli.test_bad_input import FAKE

    spec = write_yaml("s.yaml", FAKE)
    monkeypatch.setenv("ABLATE_STORAGE", f"nosuchfs://AKIAEXAMPLE:{AWS_SECRET}@bucket/dir")
    args = ["run", str(spec), "--workdir", str(tmp_path / "wd"), "--no-progress"]
    result = runner.invoke(app, args)
    assert result.exit_code == 2, _text(result)
    assert "storage 'nosuchfs://AKIAEXAMPLE:***@bucket/dir': unknown scheme" in result.stderr
    assert AWS_SECRET not in _text(result)


@pytest.mark.fast
def test_log_lines_reach_the_terminal_redacted() -> None:
    """The CLI configures no handler: records print through the last-resort handler, which
    redacts them (ablate's warnings and MLflow's alike)."""
    import logging

    from ablate.cli.errors import RedactingFilter

    assert any(isinstance(f, RedactingFilter) for f in logging.lastResort.filters)
    record = logging.LogRecord(
        "mlflow", logging.WARNING, __file__, 1, "store %s: %d retries", (DB_URI, 3), None
    )
    assert RedactingFilter().filter(record)
    assert record.getMessage() == "store postgresql://user:***@127.0.0.1/db: 3 retries"
