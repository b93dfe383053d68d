"""Which evaluations a worker records to video, and where the media go for the driver to log.

The spec's ``eval.record`` (core_policy.config.RecordConfig, never in a run key) asks for the
first K episodes of the first eval seed per task, at the last evaluation or at every one. The
worker writes them into its run directory's ``rollouts/`` and, with object-store storage,
uploads them next to the checkpoint; the eval event then carries ``media``: MLflow artifact
path -> storage location, which the driver (the only MLflow writer) fetches and logs as
``rollouts/<task>/<file>`` (ablate.tracking.rollouts).
"""

from __future__ import annotations

import warnings
from pathlib import Path
from typing import Any

from ablate.redact import redact
from ablate.storage import Store

MEDIA_DIR = "rollouts"  # in the run directory, in storage, and in the MLflow run's artifacts


def records_at(record: Any, epoch: int, last_epoch: int) -> bool:
    """Whether the evaluation at ``epoch`` is recorded (``record``: a RecordConfig)."""
    return record.episodes > 0 and (record.when == "every" or epoch == last_epoch)


def recorder(task: str, episodes: int, run_dir: Path, epoch: int) -> Any:
    """An EpisodeRecorder writing under ``run_dir/rollouts``, its files named by epoch."""
    from core_policy.record import EpisodeRecorder

    return EpisodeRecorder(task, episodes, Path(run_dir) / MEDIA_DIR, prefix=f"epoch{epoch}-")


def publish(location: str, run_dir: Path, written: list[str], remote: bool) -> dict[str, str]:
    """artifact path -> where the driver reads the file: the local path, or (``remote``)
    its uploaded copy under the run's storage ``location``."""
    out: dict[str, str] = {}
    store = Store(location) if remote else None
    for rel in written:
        name = f"{MEDIA_DIR}/{rel}"
        local = Path(run_dir) / name
        if store is None:
            out[name] = str(local)
            continue
        try:
            store.upload(local, name)
        except Exception as e:  # media are for watching: a failed upload never fails a run
            warnings.warn(
                f"rollout {name} not uploaded: {type(e).__name__}: {redact(str(e))}", stacklevel=2
            )
            continue
        out[name] = store.url(name)
    return out
