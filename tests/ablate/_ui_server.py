"""`ablate ui` as a test's background server: its output goes to a file (a pipe nobody reads
fills up with uvicorn's access log and stalls the server, shutdown included), it runs in a
session of its own, and it is always stopped: SIGTERM (MLflow forwards it to uvicorn for a
graceful shutdown), then SIGKILL to the whole session if that has not ended in 30 s."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from contextlib import contextmanager, suppress
from dataclasses import dataclass
from pathlib import Path

from tests.ablate.tracking._stores import free_port


@dataclass(frozen=True)
class ServedUi:
    port: int
    proc: subprocess.Popen
    log: Path

    def output(self) -> str:
        return self.log.read_text(errors="replace")

    def lines(self, n: int, seconds: float = 60) -> str:
        """The first n lines `ablate ui` printed, waiting for them."""
        deadline = time.time() + seconds
        while time.time() < deadline:
            text = self.output()
            if text.count("\n") >= n or self.proc.poll() is not None:
                return "".join(text.splitlines(keepends=True)[:n])
            time.sleep(0.2)
        raise AssertionError(f"ablate ui printed fewer than {n} lines: {self.output()!r}")

    def wait_until_serving(self, seconds: float = 90) -> None:
        deadline = time.time() + seconds
        while time.time() < deadline:
            if self.proc.poll() is not None:
                raise AssertionError(f"ablate ui exited early: {self.output()}")
            with socket.socket() as s:
                if s.connect_ex(("127.0.0.1", self.port)) == 0:
                    return
            time.sleep(0.5)
        raise AssertionError(f"MLflow UI did not start: {self.output()}")


@contextmanager
def served_ui(args: list[str], log: Path) -> Iterator[ServedUi]:
    """`ablate ui ARGS --port <free>` running until the block ends."""
    port = free_port()
    cmd = [sys.executable, "-m", "ablate.cli", "ui", *args, "--port", str(port)]
    with log.open("w") as out:
        proc = subprocess.Popen(cmd, stdout=out, stderr=subprocess.STDOUT, start_new_session=True)
    try:
        yield ServedUi(port, proc, log)
    finally:
        _stop(proc)


def _stop(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        proc.terminate()
        with suppress(subprocess.TimeoutExpired):
            proc.wait(timeout=30)
    with suppress(ProcessLookupError):  # uvicorn and any worker it left behind
        os.killpg(proc.pid, signal.SIGKILL)
    proc.wait(timeout=30)
