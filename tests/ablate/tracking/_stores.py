"""A team's tracking stores, started for real on loopback: PostgreSQL and `mlflow server`.

``postgres()`` runs Debian's PostgreSQL (``initdb`` + ``pg_ctl``) in a temporary data directory,
listening on 127.0.0.1 only, as a non-root user (the ``postgres`` system user when the tests
run as root: the server refuses root), and removes it afterwards. Without the binaries the
tests that need it are skipped with the reason, unless ``$ABLATE_REQUIRE_POSTGRES`` is set
(``.ci/run`` sets it): then they fail.

``mlflow_server(backend)`` is an `mlflow server` over that backend (or a sqlite file) that
serves artifacts itself (also the one ``tests/ablate/cli/test_tracking_server.py`` uses).
"""

from __future__ import annotations

import contextlib
import glob
import os
import pwd
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
import urllib.request
from collections.abc import Iterator
from pathlib import Path

import pytest

MLFLOW = str(Path(sys.executable).with_name("mlflow"))
# SQLAlchemy 2.1 maps a bare postgresql:// to psycopg 3; the dev extra installs psycopg2.
DRIVER = "postgresql+psycopg2"


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def healthy(uri: str) -> bool:
    try:
        with urllib.request.urlopen(f"{uri}/health", timeout=2) as r:
            return r.read().strip() == b"OK"
    except OSError:
        return False


def _pg_bin(name: str) -> str | None:
    found = shutil.which(name)
    if found:
        return found
    candidates = sorted(glob.glob(f"/usr/lib/postgresql/*/bin/{name}"))
    return candidates[-1] if candidates else None


def postgres_binaries() -> tuple[str, str] | None:
    initdb, pg_ctl = _pg_bin("initdb"), _pg_bin("pg_ctl")
    try:
        import psycopg2  # noqa: F401
    except ImportError:
        return None
    return (initdb, pg_ctl) if initdb and pg_ctl else None


def require_postgres() -> tuple[str, str]:
    """(initdb, pg_ctl), else skip (or fail, with $ABLATE_REQUIRE_POSTGRES) saying what is
    missing."""
    found = postgres_binaries()
    if found is None:
        why = (
            "PostgreSQL's initdb/pg_ctl or psycopg2 are not installed "
            "(`apt-get install -y postgresql`, `pip install -e .[dev]`)"
        )
        if os.environ.get("ABLATE_REQUIRE_POSTGRES"):
            pytest.fail(why + " and $ABLATE_REQUIRE_POSTGRES is set")
        pytest.skip(why)
    return found


def _as_user() -> tuple[list[str], int | None]:
    """The command prefix that runs PostgreSQL as a non-root user, and that user's uid."""
    if os.geteuid() != 0:
        return [], None
    try:
        uid = pwd.getpwnam("postgres").pw_uid
    except KeyError:
        pytest.fail("running as root, and there is no `postgres` user to run PostgreSQL as")
    return ["runuser", "-u", "postgres", "--"], uid


@contextlib.contextmanager
def postgres() -> Iterator[str]:
    """A fresh PostgreSQL on 127.0.0.1 with one empty database: its SQLAlchemy URI."""
    initdb, pg_ctl = require_postgres()
    prefix, uid = _as_user()
    root = Path(tempfile.mkdtemp(prefix="ablate-pg-"))  # not under root's 0700 pytest dir
    if uid is not None:
        os.chown(root, uid, -1)
    data, port = root / "data", free_port()
    try:
        subprocess.run(
            [*prefix, initdb, "-D", str(data), "-A", "trust", "-U", "ablate", "-E", "UTF8",
             "--no-sync"],
            check=True, capture_output=True,
        )  # fmt: skip
        options = (
            f"-c listen_addresses=127.0.0.1 -c port={port} -c unix_socket_directories='' "
            "-c fsync=off -c full_page_writes=off"
        )
        subprocess.run(
            [*prefix, pg_ctl, "-D", str(data), "-o", options, "-l", str(root / "log"), "-w",
             "-t", "120", "start"],
            check=True, capture_output=True,
        )  # fmt: skip
        try:
            import psycopg2

            conn = psycopg2.connect(host="127.0.0.1", port=port, user="ablate", dbname="postgres")
            conn.autocommit = True
            with conn.cursor() as cur:
                cur.execute("CREATE DATABASE mlflow")
            conn.close()
            yield f"{DRIVER}://ablate@127.0.0.1:{port}/mlflow"
        finally:
            subprocess.run(
                [*prefix, pg_ctl, "-D", str(data), "-m", "immediate", "-w", "stop"],
                capture_output=True,
            )  # fmt: skip
    finally:
        shutil.rmtree(root, ignore_errors=True)


@contextlib.contextmanager
def mlflow_server(backend_uri: str, root: Path) -> Iterator[str]:
    """`mlflow server` over ``backend_uri``, serving artifacts from ``root/artifacts``."""
    port = free_port()
    uri = f"http://127.0.0.1:{port}"
    # The server's job runner (huey consumers for GenAI jobs) is not needed and costs seconds.
    env = {**os.environ, "MLFLOW_SERVER_ENABLE_JOB_EXECUTION": "false"}
    env.pop("MLFLOW_TRACKING_URI", None)
    log = (root / "server.log").open("w")
    server = subprocess.Popen(
        [MLFLOW, "server", "--backend-store-uri", backend_uri,
         "--artifacts-destination", str(root / "artifacts"), "--serve-artifacts",
         "--host", "127.0.0.1", "--port", str(port), "--workers", "1"],
        env=env, stdout=log, stderr=subprocess.STDOUT, start_new_session=True, cwd=root,
    )  # fmt: skip
    try:
        deadline = time.time() + 480  # ~10 s on an idle machine; minutes on a starved one
        while not healthy(uri):
            assert server.poll() is None, (root / "server.log").read_text()[-2000:]
            assert time.time() < deadline, "the MLflow server did not become healthy"
            time.sleep(0.5)
        yield uri
    finally:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(server.pid, signal.SIGTERM)
        with contextlib.suppress(subprocess.TimeoutExpired):
            server.wait(timeout=20)
        with contextlib.suppress(ProcessLookupError):
            os.killpg(server.pid, signal.SIGKILL)
        log.close()
