"""A run's exclusive lease: at most one worker trains a run key's state at a time.

Two studies (two drivers, perhaps on two machines) may plan the same run key, and a retried
attempt may start while a lost one still runs; both would write the same checkpoint. Whoever
trains a run first takes its lease, kept next to its state in storage:

- **local storage** (a path, NFS): a file lock on ``runs/<key>/.lock`` (``filelock``). The
  kernel drops it when its process dies, so a killed worker never blocks a retry.
- **object storage** (``s3://``): file locks do not exist there, so the lease is the object
  ``runs/<key>/lease.json`` written with S3's conditional writes. Taking a free lease is a
  ``PutObject`` with ``If-None-Match: *`` (exactly one of two racing writers succeeds).
  The holder renews it every ``ttl/3`` with ``If-Match: <its ETag>``; each renewal writes a new
  counter, so a live lease's ETag keeps changing. A waiter takes over only a lease whose ETag
  it has seen *unchanged for a whole ttl* on its own monotonic clock (no clock of another
  machine is trusted), again with ``If-Match`` on that stale ETag, so of several waiters one
  wins. The ttl is the one written in the lease's body by its holder, never the waiter's own
  setting: two nodes configured differently still agree on when a lease expires.

  The holder gives the lease up by itself: it notes (on its monotonic clock) when it sent its
  last renewal that succeeded, and once that is ``ttl - margin`` ago, whatever the reason (a
  partition, a pause, a slow store), it treats the lease as lost for good. A waiter can only
  take over a full ttl after it saw that renewal land, so the holder always stops first.
  :meth:`ObjectLease.check`, called before every upload, then raises :class:`LeaseLostError`
  and the stale worker stops before overwriting anyone's state. An upload already in flight
  when that happens is stopped by the data's own fencing (:mod:`ablate.execution.run_state`).
  Release deletes the object (``If-Match``); a killed holder's lease expires after one ttl.

``$ABLATE_LEASE_TTL_S`` sets the ttl of the leases a node takes (default 60 s): the longest a
retry waits for a killed worker's lease, and the longest a worker may go unable to reach
storage before it is replaced.
"""

from __future__ import annotations

import contextlib
import json
import os
import socket
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Protocol
from urllib.parse import urlparse

from filelock import FileLock, Timeout

from ablate.storage import Store, is_local, precondition_failed

DEFAULT_TTL_S = 60.0
MARGIN_SHARE = 0.25  # the holder stops once its last good renewal is (1 - this) ttl old


class RunBusyError(RuntimeError):
    """Another process is training the same run key (e.g. a concurrent study)."""


class LeaseLostError(RuntimeError):
    """This worker no longer holds its run's lease; it must not write the run's state."""


class Lease(Protocol):
    def check(self) -> None:
        """Raise LeaseLostError unless the lease is still held (right before a write)."""


def lease_ttl() -> float:
    try:
        return max(1.0, float(os.environ.get("ABLATE_LEASE_TTL_S", DEFAULT_TTL_S)))
    except ValueError:
        return DEFAULT_TTL_S


class _FileLease:
    def check(self) -> None:  # the kernel holds the lock until this process exits
        return None


@contextmanager
def hold_run(location: str, wait_s: float | None = None) -> Iterator[Lease]:
    """Hold the lease of the run whose state lives at ``location`` (a path or a URI).

    Waits a while first (default: at least 60 s, and two ttls on object storage): after a
    driver or node is killed, its workers take seconds to be reaped (or a ttl to expire), and
    a restarted driver or a retry must not fail the run because of that.
    """
    name = location.rstrip("/").rsplit("/", 1)[-1]
    if is_local(location):
        run_dir = Path(location)
        run_dir.mkdir(parents=True, exist_ok=True)
        lock = FileLock(run_dir / ".lock", timeout=wait_s or 60.0, poll_interval=0.5)
        try:
            lock.acquire()
        except Timeout:
            raise RunBusyError(f"run {name} is being trained by another process") from None
        try:
            yield _FileLease()
        finally:
            lock.release()
        return
    lease = ObjectLease(location.rstrip("/") + "/lease.json", lease_ttl())
    lease.acquire(wait_s)
    try:
        yield lease
    finally:
        lease.release()


class ObjectLease:
    """The S3 conditional-write lease described in the module docstring."""

    def __init__(self, url: str, ttl: float, poll_s: float | None = None) -> None:
        import fsspec

        parsed = urlparse(url)
        self.bucket, self.key = parsed.netloc, parsed.path.lstrip("/")
        self.fs = fsspec.filesystem(parsed.scheme)
        self.ttl = ttl
        self.poll_s = poll_s or min(1.0, ttl / 4)
        self.owner = f"{socket.gethostname()}:{os.getpid()}"
        self.etag: str | None = None
        self.counter = 0
        self.lost: str | None = None
        self.renewed = 0.0  # monotonic time the last successful write of the lease was sent
        self._mutex = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    # -------------------------------------------------------------- S3 calls
    def _put(self, **condition: str) -> str:
        self.counter += 1
        body = json.dumps({"owner": self.owner, "counter": self.counter, "ttl_s": self.ttl})
        out = self.fs.call_s3(
            "put_object", Bucket=self.bucket, Key=self.key, Body=body.encode(), **condition
        )
        return str(out["ETag"])

    def _current(self) -> tuple[str, float] | None:
        """The lease's ETag and the ttl its holder wrote in it (None: no lease)."""
        got = Store(f"s3://{self.bucket}").read(self.key)
        if got is None:
            return None
        data, etag = got
        try:
            ttl = float(json.loads(data)["ttl_s"])
        except (ValueError, KeyError, TypeError):
            ttl = DEFAULT_TTL_S  # not a lease we wrote: wait the longest default
        return etag, max(1.0, ttl)

    # -------------------------------------------------------------- lifecycle
    def acquire(self, wait_s: float | None = None) -> None:
        """Take the lease, waiting ``wait_s`` (None: 60 s, or two of the holder's ttls)."""
        start = time.monotonic()
        seen: tuple[str | None, float] = (None, start)
        while True:
            sent = time.monotonic()
            try:
                self.etag = self._put(IfNoneMatch="*")
                break
            except OSError as e:
                if not precondition_failed(e):
                    raise
            current = self._current()
            now = time.monotonic()
            ttl = current[1] if current is not None else self.ttl
            if current is not None and current[0] != seen[0]:
                seen = (current[0], now)  # alive (or newly seen): wait a whole ttl from here
            elif current is not None and now - seen[1] >= ttl:
                sent = time.monotonic()
                try:  # unchanged for a ttl: its holder is gone; take it over (one taker wins)
                    self.etag = self._put(IfMatch=current[0])
                    break
                except OSError as e:  # another taker won, or the holder released it (404)
                    if not (precondition_failed(e) or isinstance(e, FileNotFoundError)):
                        raise
                    seen = (None, now)
            limit = wait_s if wait_s is not None else max(60.0, 2 * ttl + 5)
            if now - start > limit:
                raise RunBusyError(
                    f"run {self.key.rsplit('/', 2)[-2]} is being trained by another process "
                    f"(its lease s3://{self.bucket}/{self.key} is held)"
                )
            time.sleep(self.poll_s)
        self.renewed = sent
        self._thread = threading.Thread(target=self._renew_loop, daemon=True, name="lease")
        self._thread.start()

    def _expired(self) -> bool:
        """True once the last good renewal was sent ``ttl - margin`` ago (marks it lost)."""
        age = time.monotonic() - self.renewed
        if self.lost is None and age > self.ttl * (1 - MARGIN_SHARE):
            self.lost = f"no renewal reached storage for {age:.1f}s (ttl {self.ttl:g}s)"
        return self.lost is not None

    def _renew(self) -> None:
        with self._mutex:
            if self.etag is None or self._expired():
                return
            sent = time.monotonic()
            try:
                self.etag = self._put(IfMatch=self.etag)
                self.renewed = sent
            except Exception as e:  # any failure to reach storage counts
                if precondition_failed(e) or isinstance(e, FileNotFoundError):
                    self.lost = f"taken over or expired ({e})"
                # else unreachable storage: keep the ETag and retry, until the age says lost
            self._expired()

    def _renew_loop(self) -> None:
        while not self._stop.wait(self.ttl / 3):
            self._renew()

    def check(self) -> None:
        self._renew()
        if self.lost is not None:
            raise LeaseLostError(f"lost the lease s3://{self.bucket}/{self.key}: {self.lost}")

    def release(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5)
        with self._mutex:
            if self.lost is None and self.etag is not None:
                with contextlib.suppress(OSError):  # taken over meanwhile: theirs now
                    self.fs.call_s3(
                        "delete_object", Bucket=self.bucket, Key=self.key, IfMatch=self.etag
                    )
            self.etag = None
