"""One study, many drivers, one store: the study's lease lives in the tracking store.

Against the stores a team shares: a sqlite file, PostgreSQL directly, and an `mlflow server`
over PostgreSQL (one PostgreSQL and one server for the module, on loopback). A second driver
in another work directory is refused, naming the holder, and leaves the first one's live run
alone; a holder paused (SIGSTOP) past its ttl is taken over and, continued, writes nothing
more; a killed holder on this machine is taken over at once; ``ablate status`` and ``ablate
plan`` leave the store byte- (sqlite) or row-identical (PostgreSQL).
"""

from __future__ import annotations

import hashlib
import os
import signal
import socket
import subprocess
import sys
import textwrap
import time
import uuid
from collections.abc import Iterator
from pathlib import Path

import pytest
from mlflow.tracking import MlflowClient
from typer.testing import CliRunner

from ablate import vocab
from ablate.cli import app
from ablate.plan.runs import plan
from ablate.spec.loading import load_spec
from ablate.tracking.study_lease import study_holder
from ablate.tracking.tracker import Tracker
from ablate.workdir import StudyBusyError, Workdir
from tests.ablate.conftest import fake_study
from tests.ablate.tracking._stores import mlflow_server, postgres

pytestmark = [pytest.mark.subprocess, pytest.mark.server]

ROOT = Path(__file__).resolve().parents[3]
runner = CliRunner()
TTL_S = "2"  # the holders' ttl here: a paused holder is stale after 2 s


@pytest.fixture(scope="module")
def pg_uri() -> Iterator[str]:
    with postgres() as uri:
        yield uri


@pytest.fixture(scope="module")
def pg_server(pg_uri: str, tmp_path_factory: pytest.TempPathFactory) -> Iterator[str]:
    with mlflow_server(pg_uri, tmp_path_factory.mktemp("pg-server")) as uri:
        yield uri


@pytest.fixture(scope="module")
def sqlite_uri(tmp_path_factory: pytest.TempPathFactory) -> str:
    uri = f"sqlite:///{tmp_path_factory.mktemp('shared') / 'mlflow.db'}"
    MlflowClient(uri).search_experiments()  # the schema, once for the module
    return uri


@pytest.fixture(params=["sqlite", "postgresql", "server"])
def store(request: pytest.FixtureRequest) -> str:
    if request.param == "postgresql":
        request.getfixturevalue("pg_server")  # the server creates the schema first
    name = {"sqlite": "sqlite_uri", "postgresql": "pg_uri", "server": "pg_server"}
    return request.getfixturevalue(name[request.param])


def _spec(write_yaml, name: str) -> Path:
    return write_yaml(f"{name}.yaml", fake_study(name=name, tasks=["reach-v3"], seeds=[0]))


def _driving(tracker: Tracker, spec_path: Path) -> str:
    """What a driver has written when it is stopped mid-study: a RUNNING run with a loss."""
    spec = load_spec(spec_path)
    exp_id, parent_id = tracker.begin_study(spec)
    run_id = tracker.start_run(exp_id, parent_id, plan(spec)[0], None, attempt=1)
    tracker.log_metrics(run_id, {"loss": 0.5}, 1)
    return run_id


def test_a_second_driver_is_refused_naming_the_holder(
    store: str, fake_benchmark, write_yaml, tmp_path: Path
) -> None:
    name = f"shared-{uuid.uuid4().hex[:8]}"
    spec = _spec(write_yaml, name)
    first = Workdir.resolve(tmp_path / "a", store)
    tracker = Tracker(first)
    with tracker.hold(name):
        run_id = _driving(tracker, spec)
        args = ["run", str(spec), "--workdir", str(tmp_path / "b"), "--tracking-uri", store]
        result = runner.invoke(app, [*args, "--no-progress"])
        text = result.output
        assert result.exit_code == 2, text
        assert "is being run by another driver against this tracking store" in text
        for part in (socket.gethostname(), f"pid {os.getpid()}", str(first.root), "since"):
            assert part in text, text
        assert "Traceback" not in text
        run = tracker.client.get_run(run_id)  # the first driver's run: live, untouched
        assert run.info.status == "RUNNING" and vocab.TAG_ERROR not in run.data.tags
        assert [m.value for m in tracker.client.get_metric_history(run_id, "loss")] == [0.5]
        status = runner.invoke(app, ["status", str(spec), "--workdir", str(tmp_path / "b"),
                                     "--tracking-uri", store, "--json"])  # fmt: skip
        assert status.exit_code == 0, status.output
        assert '"status": "running"' in status.stdout  # live: its driver holds the lease
    holder = study_holder(MlflowClient(store), name)
    assert holder is not None and holder.released and not holder.live()


_HOLDER = textwrap.dedent(
    """
    import sys
    from ablate.tracking.tracker import Tracker
    from ablate.workdir import Workdir

    workdir, uri, study = sys.argv[1:4]
    tracker = Tracker(Workdir.resolve(workdir, uri))
    exp_id = tracker.experiment_id(study, create=True)
    run_id = tracker.client.create_run(exp_id).info.run_id
    with tracker.hold(study):
        print(run_id, flush=True)
        step = 0
        while True:  # one point per line read: the test pauses it between two writes
            try:
                tracker.log_metrics(run_id, {"beat": step}, step)
            except Exception as e:
                print(f"stopped: {type(e).__name__}: {e}", flush=True)
                sys.exit(3)
            print(f"wrote {step}", flush=True)
            step += 1
            sys.stdin.readline()
    """
)


def _holder(tmp_path: Path, uri: str, study: str) -> tuple[subprocess.Popen, str]:
    script = tmp_path / "holder.py"
    script.write_text(_HOLDER)
    env = {**os.environ, "PYTHONPATH": str(ROOT), "ABLATE_STUDY_LEASE_TTL_S": TTL_S}
    proc = subprocess.Popen(
        [sys.executable, str(script), str(tmp_path / "holder-wd"), uri, study],
        stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
        env=env, cwd=ROOT,
    )  # fmt: skip
    assert proc.stdout is not None
    run_id = proc.stdout.readline().strip()
    assert len(run_id) == 32, run_id + proc.stdout.read()
    assert proc.stdout.readline().startswith("wrote 0")
    return proc, run_id


def _next(proc: subprocess.Popen) -> str:
    """Let the holder write once more: its report (its warnings, on stderr, skipped)."""
    assert proc.stdin is not None and proc.stdout is not None
    proc.stdin.write("\n")
    proc.stdin.flush()
    while (line := proc.stdout.readline()) and not line.startswith(("wrote", "stopped")):
        pass
    return line


@pytest.mark.parametrize("backend", ["server"])
def test_a_paused_holder_is_taken_over_and_writes_nothing_after(
    backend: str, pg_server: str, tmp_path: Path
) -> None:
    name = f"paused-{uuid.uuid4().hex[:8]}"
    proc, run_id = _holder(tmp_path, pg_server, name)
    try:
        assert _next(proc).startswith("wrote 1")
        other = Tracker(Workdir.resolve(tmp_path / "other", pg_server))
        with pytest.raises(StudyBusyError, match=f"pid {proc.pid}, workdir"), other.hold(name):
            pass
        os.kill(proc.pid, signal.SIGSTOP)  # between two writes, as a paused driver
        client = MlflowClient(pg_server)
        holder = study_holder(client, name)
        assert holder is not None and holder.ttl_s == float(TTL_S)
        deadline = time.monotonic() + 60
        while holder.live():  # its heartbeat ages past its ttl
            assert time.monotonic() < deadline
            time.sleep(0.2)
        with other.hold(name):
            exp_id = other.experiment_id(name)
            assert exp_id is not None
            other.mark_stale(exp_id)  # the new driver owns the study: the old run is KILLED
            os.kill(proc.pid, signal.SIGCONT)
            line = _next(proc)
            assert line.startswith("stopped: StudyLeaseLost"), line
            assert proc.wait(timeout=60) == 3
            assert client.get_run(run_id).info.status == "KILLED"
            steps = [m.step for m in client.get_metric_history(run_id, "beat")]
            assert sorted(steps) == [0, 1]  # nothing after the pause reached the store
            current = study_holder(client, name)
            assert current is not None and current.pid == os.getpid() and current.live()
    finally:
        if proc.poll() is None:
            os.kill(proc.pid, signal.SIGCONT)
            proc.kill()
            proc.wait()


def test_a_killed_holder_on_this_machine_is_taken_over_at_once(
    sqlite_uri: str, fake_benchmark, write_yaml, tmp_path: Path
) -> None:
    """...and the time it drove, which it never logged itself, joins the study's wall time:
    from its start to its last heartbeat."""
    name = f"killed-{uuid.uuid4().hex[:8]}"
    proc, _ = _holder(tmp_path, sqlite_uri, name)
    time.sleep(1.5)  # a few heartbeats (every ttl/3)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    other = Tracker(Workdir.resolve(tmp_path / "other", sqlite_uri))
    holder = study_holder(other.client, name)
    assert holder is not None and holder.live()  # by its heartbeat; but its pid is gone
    with other.hold(name) as lease:
        assert lease.holder is not None and lease.holder.generation == holder.generation + 1
        assert lease.took_over == holder
        _, parent_id = other.begin_study(load_spec(_spec(write_yaml, name)))
    walls = other.client.get_metric_history(parent_id, vocab.METRIC_STUDY_WALL)
    assert [w.value for w in walls] == [pytest.approx(holder.heartbeat - holder.since)]
    assert walls[0].value > 0.5


def _fingerprint(store: str, pg_uri: str | None) -> object:
    """The sqlite file's bytes, or every row of every table of the PostgreSQL database."""
    if store.startswith("sqlite:///"):
        return hashlib.sha256(Path(store.removeprefix("sqlite:///")).read_bytes()).hexdigest()
    import psycopg2

    assert pg_uri is not None
    conn = psycopg2.connect(pg_uri.replace("postgresql+psycopg2", "postgresql"))
    try:
        with conn.cursor() as cur:
            cur.execute(
                "SELECT table_name FROM information_schema.tables WHERE table_schema = 'public'"
            )
            tables = sorted(t for (t,) in cur.fetchall())
            rows = {}
            for table in tables:
                cur.execute(f'SELECT * FROM "{table}"')
                rows[table] = sorted(map(repr, cur.fetchall()))
            return rows
    finally:
        conn.close()


def test_status_and_plan_only_read(
    store: str, request: pytest.FixtureRequest, fake_benchmark, write_yaml, tmp_path: Path
) -> None:
    name = f"readonly-{uuid.uuid4().hex[:8]}"
    spec = _spec(write_yaml, name)
    wd = Workdir.resolve(tmp_path / "wd", store)
    tracker = Tracker(wd)
    _driving(tracker, spec)  # a driver that stopped (no lease): its run reads killed
    client = tracker.client
    exp_id = tracker.experiment_id(name)
    assert exp_id is not None
    client.delete_experiment_tag(exp_id, "mlflow.experimentKind")  # as an older experiment
    gone = _spec(write_yaml, f"{name}-gone")
    _driving(tracker, gone)
    client.delete_experiment(tracker.experiment_id(f"{name}-gone"))
    pg = None if store.startswith("sqlite") else request.getfixturevalue("pg_uri")
    before = _fingerprint(store, pg)
    common = ["--workdir", str(wd.root), "--tracking-uri", store]
    for args in (
        ["status", str(spec), "--json"], ["status", str(spec)], ["status", "--json"],
        ["status", str(gone), "--json"], ["plan", str(spec), "--json"], ["plan", str(gone)],
    ):  # fmt: skip
        result = runner.invoke(app, [*args, *common])
        assert result.exit_code == 0, (args, result.output)
    assert _fingerprint(store, pg) == before
    assert client.get_experiment_by_name(f"{name}-gone").lifecycle_stage == "deleted"
