"""Starting or joining Ray: a quiet, fresh local instance by default, or a cluster by address.

Kept apart from the executor so that the command line can name its errors without importing
Ray, and so that tests and benches start Ray the way `ablate run` does.
"""

from __future__ import annotations

import contextlib
import logging
import os
import socket
import sys
import tempfile
import threading
from collections.abc import Iterator
from pathlib import Path
from typing import Any


class RayUnavailableError(RuntimeError):
    """``--address``/$RAY_ADDRESS names no reachable cluster (a user-facing error)."""


def init_ray(address: str | None, runtime_env: dict[str, Any] | None = None) -> bool:
    """Start a quiet local Ray, or join ``address``/$RAY_ADDRESS; True if this call started it.

    ``runtime_env`` is merged into Ray's (tests use it to install their fault hooks).
    """
    import ray

    if ray.is_initialized():
        return False
    logging.getLogger("ray").setLevel(logging.ERROR)
    address = address or os.environ.get("RAY_ADDRESS") or None
    kwargs: dict[str, Any] = {"logging_level": logging.ERROR, "log_to_driver": False}
    root = Path(__file__).resolve().parents[2]  # the checkout: ablate/ and core_policy/
    if address is None:
        # Local workers import ablate/core_policy from this checkout even when not installed.
        paths = [p for p in os.environ.get("PYTHONPATH", "").split(os.pathsep) if p]
        os.environ["PYTHONPATH"] = os.pathsep.join(
            [str(root), *(p for p in paths if p != str(root))]
        )
        kwargs["include_dashboard"] = False
    else:
        _check_reachable(address)
        # Cluster nodes run exactly the driver's code (run keys assume it): ship both packages.
        # Their third-party dependencies (torch, metaworld, ...) must be installed on the nodes.
        kwargs["runtime_env"] = {"py_modules": [str(root / "ablate"), str(root / "core_policy")]}
    if runtime_env:
        kwargs["runtime_env"] = {**kwargs.get("runtime_env", {}), **runtime_env}
    try:
        with _native_stderr_filtered(NATIVE_NOISE):
            # "local": always a fresh local instance, never a cluster some earlier `ray start`
            # left recorded in /tmp/ray (a dead one makes ray.init wait for minutes).
            ray.init(address=address or "local", **kwargs)
    except ConnectionError as e:
        raise RayUnavailableError(f"cannot connect to the Ray cluster at {address}: {e}") from None
    stop_on_sigterm()
    return True


# Set by SIGTERM; the executor's loop raises KeyboardInterrupt at its next poll, between two
# tracking writes, never inside one (a write cut by an exception can leave sqlite locked).
TERMINATED = threading.Event()


def stop_on_sigterm() -> None:
    """SIGTERM stops the driver as Ctrl-C does: running runs are cancelled and recorded KILLED,
    the study's lease released, the process exits 130; the next `ablate run` resumes them
    from their checkpoints. A scheduler's time limit (SLURM's --signal, `scancel`, Kubernetes)
    sends SIGTERM, often twice (`scancel` signals every process, and the batch script forwards
    its own): the handler only sets TERMINATED, which the executor polls. Installed again after
    ray.init, whose own handler only logs it."""
    import signal

    def terminate(signum: int, frame: Any) -> None:
        TERMINATED.set()

    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGTERM, terminate)


def raise_if_terminated() -> None:
    """At a safe point of a long loop: KeyboardInterrupt once SIGTERM has arrived."""
    if TERMINATED.is_set():
        raise KeyboardInterrupt("SIGTERM")


# Informational lines Ray's C++ core writes to fd 2 during ray.init, before any log level
# applies (the first start on a machine generates ~/.ray/auth_token and says so).
NATIVE_NOISE = ("Generated new authentication token",)


@contextlib.contextmanager
def _native_stderr_filtered(noise: tuple[str, ...]) -> Iterator[None]:
    """Capture what native code writes to fd 2 meanwhile; pass on every line but ``noise``."""
    sys.stderr.flush()
    saved = os.dup(2)
    with tempfile.TemporaryFile(mode="w+b") as captured:
        os.dup2(captured.fileno(), 2)
        try:
            yield
        finally:
            os.dup2(saved, 2)
            os.close(saved)
            captured.seek(0)
            for line in captured.read().decode(errors="replace").splitlines(keepends=True):
                if not any(n in line for n in noise):
                    sys.stderr.write(line)
            sys.stderr.flush()


def _check_reachable(address: str, timeout_s: float = 5.0) -> None:
    """Fail in seconds on a wrong host:port (Ray itself retries for minutes)."""
    host, sep, port = address.removeprefix("ray://").rpartition(":")
    if not sep or not port.isdigit():
        return  # "auto" and other forms are Ray's to resolve
    try:
        socket.create_connection((host, int(port)), timeout=timeout_s).close()
    except OSError as e:
        raise RayUnavailableError(f"no Ray cluster at {address}: {e}") from None
