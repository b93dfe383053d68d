"""The run lease keeps a second writer out, with real processes and signals on moto's S3 server:
a holder paused past its ttl, or cut off from storage, stops by itself and commits nothing a
reader sees; a stale write that gets past its lease is refused by the journal's ETag; and
nodes configured with different ttls agree on the one written in the lease."""

from __future__ import annotations

import hashlib
import os
import queue
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import pytest

from ablate.execution.lease import LeaseLostError, RunBusyError, hold_run
from ablate.execution.run_state import (
    CHECKPOINT,
    JOURNAL,
    RunState,
    _download,
    open_run_state,
    stored_checkpoint,
)
from ablate.storage import Store
from tests.ablate._s3 import S3

pytestmark = [pytest.mark.s3, pytest.mark.subprocess]

ROOT = Path(__file__).resolve().parents[3]


class _Holder:
    """tests/ablate/execution/_holder.py in a subprocess; its stdout lines on a queue."""

    def __init__(self, mode: str, location: str, s3: S3, ttl: float) -> None:
        env = {**os.environ, **s3.env(), "ABLATE_LEASE_TTL_S": str(ttl)}
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "tests.ablate.execution._holder", mode, location],
            cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
        )  # fmt: skip
        self.lines: queue.Queue[str] = queue.Queue()
        self.seen: list[str] = []
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            self.lines.put(line.strip())

    def wait_for(self, prefix: str, timeout: float = 60) -> str:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            try:
                line = self.lines.get(timeout=0.5)
            except queue.Empty:
                assert self.proc.poll() is None, f"holder exited: {self.seen[-5:]}"
                continue
            self.seen.append(line)
            if line.startswith(prefix):
                return line
        raise AssertionError(f"holder never printed {prefix!r}: {self.seen[-5:]}")

    def drain(self) -> list[str]:
        while True:
            try:
                self.seen.append(self.lines.get(timeout=0.5))
            except queue.Empty:
                return self.seen

    def stop(self) -> None:
        if self.proc.poll() is None:
            os.kill(self.proc.pid, signal.SIGKILL)
        self.proc.wait(timeout=30)


@contextmanager
def holder(mode: str, location: str, s3: S3, ttl: float) -> Iterator[_Holder]:
    h = _Holder(mode, location, s3, ttl)
    try:
        yield h
    finally:
        h.stop()


def _stored(location: str) -> tuple[bytes | None, str | None]:
    """What a reader of storage sees: the journal, and the checkpoint generation it names."""
    got = Store(location).read(JOURNAL)
    return (None if got is None else got[0]), stored_checkpoint(location)


def _commit(state: RunState, epoch: int) -> None:
    path = state.dir / CHECKPOINT
    path.write_bytes(f"epoch {epoch} by {state.token}".encode())
    state.record_checkpoint(epoch, hashlib.sha256(path.read_bytes()).hexdigest())
    state.on_checkpoint(epoch, path)


def test_a_holder_paused_past_its_ttl_commits_nothing_after_a_takeover(s3_server) -> None:
    location = s3_server.uri("fence-stop", "runs", "k")
    with holder("commit", location, s3_server, ttl=3) as stale:
        stale.wait_for("committed 2")
        os.kill(stale.proc.pid, signal.SIGSTOP)
        with open_run_state(location) as taker:  # waits out the silent lease's ttl (3 s)
            seen = _stored(location)
            assert seen[1] is not None
            os.kill(stale.proc.pid, signal.SIGCONT)
            assert stale.proc.wait(timeout=60) == 3
            assert any(line.startswith("lost") for line in stale.drain())
            assert _stored(location) == seen  # nothing the stale holder did reached a reader
            _commit(taker, 99)  # the new holder's state is intact and its own
            assert stored_checkpoint(location).startswith(f"ckpt/000099-{taker.token}/")


class _Held:
    """A lease that still says held: a write already past its check when the lease expired."""

    def check(self) -> None:
        return None


def test_the_journal_etag_refuses_a_write_that_got_past_its_lease(s3_server, tmp_path) -> None:
    location = s3_server.uri("fence-etag", "runs", "k")
    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    stale = RunState(location, tmp_path / "a", _Held())
    _download(stale)
    _commit(stale, 1)
    taker = RunState(location, tmp_path / "b", _Held())
    _download(taker)  # the takeover rewrites the journal: the stale ETag is dead
    seen = stored_checkpoint(location)
    with pytest.raises(LeaseLostError, match="another attempt took over"):
        _commit(stale, 2)
    assert stored_checkpoint(location) == seen == f"ckpt/000001-{stale.token}/{CHECKPOINT}"
    _commit(taker, 2)  # and the taker's next commit clears the stale upload away
    names = Store(location).names("ckpt")
    assert not any(stale.token in n and "000002" in n for n in names) and len(names) == 2


def test_a_holder_cut_off_from_storage_stops_itself(tmp_path) -> None:
    from moto.server import ThreadedMotoServer

    server = ThreadedMotoServer(ip_address="127.0.0.1", port=0, verbose=False)
    server.start()
    host, port = server.get_host_and_port()
    s3 = S3(f"http://{host}:{port}", "cut-off")
    import boto3

    client = boto3.client("s3", endpoint_url=s3.endpoint, region_name="us-east-1",
                          aws_access_key_id="testing", aws_secret_access_key="testing")  # fmt: skip
    client.create_bucket(Bucket=s3.bucket)
    location = s3.uri("runs", "k")
    try:
        with holder("commit", location, s3, ttl=3) as cut:
            cut.wait_for("committed 2")
            server.stop()  # the partition: no request reaches storage
            time.sleep(4)  # longer than the ttl
            server = ThreadedMotoServer(ip_address="127.0.0.1", port=port, verbose=False)
            server.start()  # storage is back, but the holder must not carry on
            cut.wait_for("lost")
            before_restart = [x for x in cut.seen if x.startswith("committed")]
            assert cut.proc.wait(timeout=60) == 3
            body = client.get_object(Bucket=s3.bucket, Key="runs/k/events.jsonl")["Body"].read()
            last = before_restart[-1].split()[-1]
            assert f'"step": {last}, "sha256"' in body.decode()  # its last commit before the cut
            assert f'"step": {int(last) + 1}, "sha256"' not in body.decode()
    finally:
        server.stop()


def test_nodes_with_different_ttls_follow_the_lease(s3_server, monkeypatch) -> None:
    location = s3_server.uri("ttl", "runs", "k")
    monkeypatch.setenv("ABLATE_LEASE_TTL_S", "1")  # this node's own setting: 1 s
    with holder("hold", location, s3_server, ttl=6) as long:  # renews every 2 s
        long.wait_for("held")
        # By its own 1 s ttl this node would steal the live lease between two renewals.
        with pytest.raises(RunBusyError), hold_run(location, wait_s=5):
            pass
    monkeypatch.setenv("ABLATE_LEASE_TTL_S", "600")
    location = s3_server.uri("ttl", "runs", "other")
    with holder("hold", location, s3_server, ttl=1) as short:
        short.wait_for("held")
        short.stop()  # SIGKILL: its lease is silent from now on
        with hold_run(location, wait_s=20) as lease:  # its 1 s ttl, not this node's 600 s
            lease.check()
