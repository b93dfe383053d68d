"""A real Ray cluster on loopback, node by node (`ray start --block`), for tests and benches.

Each node is a process group of its own with a $RAY_TMPDIR of its own, so one node can be
SIGKILLed as a machine dies (its group, then whatever else carries its $RAY_TMPDIR: Ray's
agents leave the group) without touching the other nodes or any Ray that already runs on this
machine. (Ray 2.61 keeps a joining node's session files in the head's directory; the variable
still marks the node's processes.) Both nodes share one host: a driver joining by address
attaches to the head's raylet (Ray prefers the head node among several on one host), so losing
the other node never cuts the driver off.
"""

from __future__ import annotations

import contextlib
import os
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

RAY = str(Path(sys.executable).with_name("ray"))

# The head notices a killed node within ~10 s instead of ~30 s; a loaded machine starts Ray's
# Python agents slowly, so the raylet waits for them (tests/ablate/execution/test_cluster_storage).
NODE_ENV = {
    "RAY_USAGE_STATS_ENABLED": "0",
    "RAY_health_check_period_ms": "1000",
    "RAY_health_check_timeout_ms": "2000",
    "RAY_health_check_failure_threshold": "5",
    "RAY_agent_register_timeout_ms": "600000",
    "RAY_raylet_start_wait_time_s": "600",
}


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def short_tmp(prefix: str) -> Path:
    """A fresh directory under /tmp: Ray's socket paths must stay short."""
    return Path(tempfile.mkdtemp(prefix=prefix, dir="/tmp"))


def start_node(*args: str, cpus: float, tmp: Path, log: Path | None = None) -> subprocess.Popen:
    """`ray start --block` with ``cpus`` CPUs: the node lives exactly as long as this process
    group. ``args``: ``--head --port P`` or ``--address HOST:P``."""
    env = {**os.environ, **NODE_ENV, "RAY_TMPDIR": str(tmp)}
    env.pop("RAY_ADDRESS", None)
    cmd = [RAY, "start", "--block", "--num-cpus", str(cpus), "--node-ip-address", "127.0.0.1",
           "--disable-usage-stats", "--object-store-memory", str(80 * 2**20), *args]  # fmt: skip
    with contextlib.ExitStack() as stack:
        out = stack.enter_context(log.open("a")) if log is not None else subprocess.DEVNULL
        return subprocess.Popen(
            cmd, env=env, stdout=out, stderr=subprocess.STDOUT, start_new_session=True, cwd=tmp
        )


def start_head(port: int, cpus: float, tmp: Path, log: Path | None = None) -> subprocess.Popen:
    return start_node("--head", "--port", str(port), "--include-dashboard", "false",
                      cpus=cpus, tmp=tmp, log=log)  # fmt: skip


def stop_node(proc: subprocess.Popen, tmp: Path, sig: int = signal.SIGTERM) -> None:
    """Stop a node: ``sig`` to its process group (SIGKILL: the machine dies), SIGKILL after
    20 s, then SIGKILL whatever of it left the group."""
    with contextlib.suppress(ProcessLookupError):
        os.killpg(proc.pid, sig)
    with contextlib.suppress(subprocess.TimeoutExpired):
        proc.wait(timeout=20)
    with contextlib.suppress(ProcessLookupError):
        os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    reap(tmp)


def reap(tmp: Path) -> None:
    """SIGKILL every process whose $RAY_TMPDIR is ``tmp`` (one node's, whatever its group)."""
    mark = f"RAY_TMPDIR={tmp}".encode()
    for proc in Path("/proc").iterdir():
        if not proc.name.isdigit() or int(proc.name) == os.getpid():
            continue
        with contextlib.suppress(OSError):
            if mark in (proc / "environ").read_bytes().split(b"\0"):
                os.kill(int(proc.name), signal.SIGKILL)


def alive_nodes(address: str) -> int | None:
    """How many nodes of the cluster at ``address`` are alive (None: not reachable yet),
    asked by a short-lived driver of its own, so the caller never holds a Ray connection."""
    code = (f"import ray; ray.init(address='{address}', logging_level='ERROR'); "
            "print(sum(n['Alive'] for n in ray.nodes()))")  # fmt: skip
    env = {k: v for k, v in os.environ.items() if k != "RAY_ADDRESS"}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env)
    lines = out.stdout.split()
    return int(lines[-1]) if out.returncode == 0 and lines and lines[-1].isdigit() else None


def wait_nodes(address: str, n: int, timeout: float = 300) -> None:
    deadline = time.time() + timeout
    while (alive := alive_nodes(address)) != n:
        if time.time() > deadline:
            raise RuntimeError(f"the cluster at {address} has {alive} alive nodes, not {n}")
        time.sleep(1)
