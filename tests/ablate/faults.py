"""TEST-ONLY fault injection. Production code never imports this module nor reads its file.

A fault is ``variant[:epoch[:mode]]``: mode ``once`` raises once (then disarms itself: a
transient failure a retry gets past), ``raise`` (default) raises in the training loop at
the end of ``epoch`` (default 1); ``exit`` kills the worker process abruptly (a crashed or
OOM-killed worker), every time; ``exit-once`` kills it once (a machine failure a relaunch
gets past). Faults reach code through ``ablate.execution.worker.EPOCH_HOOKS``:

- in process, a test appends ``hook(Fault(...))`` (monkeypatched list);
- in Ray workers, ``ray_runtime_env(path)`` makes every worker process run :func:`install` at
  start-up (Ray's ``worker_process_setup_hook``); the installed hook reads the faults armed in
  ``path`` at the end of each epoch, so one Ray session serves tests with different faults.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

_FILE_VAR = "ABLATE_TESTS_FAULTS_FILE"  # set only in the runtime_env of the tests' Ray


@dataclass(frozen=True)
class Fault:
    epoch: int = 1
    mode: str = "raise"

    def trigger(self, epoch: int) -> None:
        if epoch != self.epoch:
            return
        if self.mode == "exit":
            os._exit(17)
        raise RuntimeError(f"fault injected at epoch {epoch} (tests/ablate/faults.py)")


def parse(text: str, variant: str) -> Fault | None:
    """The fault armed for ``variant`` in ``"dp3:3:exit, ours"``-style text, if any."""
    for item in filter(None, (t.strip() for t in text.replace("\n", ",").split(","))):
        name, *rest = item.split(":")
        if name == variant:
            epoch = int(rest[0]) if rest and rest[0] else 1
            return Fault(epoch, rest[1] if len(rest) > 1 else "raise")
    return None


def hook(fault: Fault, variant: str | None = None) -> Any:
    """An ablate.execution.worker epoch hook that triggers ``fault`` (for ``variant``, or any run)."""

    def on_epoch(run: Any, epoch: int) -> None:
        if variant is None or run.variant == variant:
            fault.trigger(epoch)

    return on_epoch


def _from_file(run: Any, epoch: int) -> None:
    path = os.environ.get(_FILE_VAR)
    if not path:
        return
    try:
        text = Path(path).read_text()
    except FileNotFoundError:
        return
    fault = parse(text, run.variant)
    if fault is not None and fault.epoch == epoch and fault.mode in ("once", "exit-once"):
        rest = [
            t for t in text.replace("\n", ",").split(",") if t.strip().split(":")[0] != run.variant
        ]
        Path(path).write_text(",".join(rest))  # transient: the retry finds it disarmed
        if fault.mode == "exit-once":
            os._exit(17)
        raise RuntimeError(f"transient fault injected at epoch {epoch} (tests/ablate/faults.py)")
    if fault is not None:
        fault.trigger(epoch)


def install() -> None:
    """Ray worker_process_setup_hook: arm the file-driven hook in this worker process."""
    from ablate.execution import worker

    if _from_file not in worker.EPOCH_HOOKS:
        worker.EPOCH_HOOKS.append(_from_file)


def ray_runtime_env(path: Path) -> dict[str, Any]:
    """The runtime_env for ``init_ray`` that installs the hook, reading faults from ``path``."""
    return {
        "worker_process_setup_hook": "tests.ablate.faults.install",
        "env_vars": {_FILE_VAR: str(path)},
    }


@dataclass
class Armory:
    """The faults file of one Ray session: ``arm("dp3:1")`` before a study, ``disarm()`` after."""

    path: Path

    def arm(self, text: str) -> None:
        self.path.write_text(text)

    def disarm(self) -> None:
        self.path.write_text("")
