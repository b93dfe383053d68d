"""Which failures of an attempt belong to the machine rather than to the run, and what the
driver does about them.

A worker killed by Ray's memory monitor (the node ran low on memory: often another process's
fault), a worker process that crashed or a node that died says nothing about the run's
configuration: the run is relaunched, resuming from its last checkpoint, up to
:data:`INFRA_RETRIES` times, whatever ``--retries`` says (which counts the run's own errors).
Seen on the way to the ablation study: a benchmark beside the study took 10 GB, Ray's monitor
killed five training workers and the driver's event actor, and every run was marked failed.
"""

from __future__ import annotations

import tempfile
from pathlib import Path
from typing import Any

from ablate.execution.journal import Journal
from ablate.execution.run_state import JOURNAL
from ablate.storage import Store, is_local

INFRA_RETRIES = 2  # relaunches after machine failures, besides the --retries budget


def is_infrastructure(error: BaseException) -> bool:
    """An OOM kill, a crashed worker process or a dead node (not an error the run raised)."""
    import ray.exceptions as rex

    kinds = (rex.OutOfMemoryError, rex.WorkerCrashedError, rex.NodeDiedError)
    return isinstance(error, kinds) or isinstance(getattr(error, "cause", None), kinds)


def stored_events(location: str) -> list[dict[str, Any]]:
    """The training and evaluation events of the run's journal in storage (local or object):
    what the driver replays through its (idempotent) tracker when a run finishes, so events
    lost with a killed event actor still reach MLflow."""
    if is_local(location):
        records = Journal(Path(location) / JOURNAL).records()
    else:
        with tempfile.TemporaryDirectory(prefix="ablate-journal-") as tmp:
            path = Path(tmp) / JOURNAL
            if not Store(location).download(JOURNAL, path):
                return []
            records = Journal(path).records()
    return [r for r in records if r.get("type") in ("train", "eval")]


def describe(error: BaseException) -> str:
    """A one-line cause first (for tables and tags), then the remote traceback."""
    import ray.exceptions as rex

    if isinstance(error, rex.RayTaskError):
        cause = getattr(error, "cause", None) or error
        if isinstance(cause, rex.RayTaskError) and cause is not error:
            return describe(cause)
        return f"{type(cause).__name__}: {cause}\n{error}"
    if isinstance(error, rex.WorkerCrashedError | rex.NodeDiedError | rex.TaskCancelledError):
        return f"worker died: {type(error).__name__}: {error}"
    return f"{type(error).__name__}: {error}"
