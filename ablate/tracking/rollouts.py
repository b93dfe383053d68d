"""Rollout media as MLflow artifacts of a run: ``rollouts/<task>/<file>.mp4`` and its PNG.

Workers write the media to their run's storage and name them in the eval event
(ablate.execution.rollouts); the driver logs them here, as it logs the final checkpoint, so
MLflow is still written by one process only. Readers (the report's rollouts.md, ``ablate
eval``) list them with :func:`rollout_artifacts`.
"""

from __future__ import annotations

import tempfile
import warnings
from pathlib import Path

from mlflow.tracking import MlflowClient

from ablate.redact import redact
from ablate.storage import fetch

MEDIA_DIR = "rollouts"
VIDEO_SUFFIXES = (".mp4", ".webp")


def log_rollouts(client: MlflowClient, run_id: str, media: dict[str, str]) -> list[str]:
    """Log every ``artifact path -> storage location`` of ``media``; the paths logged.

    A file storage no longer holds (a replayed event after a cleanup), or one that cannot be
    read or logged (a warning), is skipped: media are for watching, and a missing one must not
    fail a run whose numbers are all there.
    """
    logged = []
    with tempfile.TemporaryDirectory() as tmp:
        for name, url in sorted(media.items()):
            folder = str(Path(name).parent)
            try:
                local = fetch(url, Path(tmp))
                if local is None:
                    continue
                client.log_artifact(run_id, str(local), None if folder == "." else folder)
            except Exception as e:  # a video never stops a study's driver
                warnings.warn(
                    f"rollout {name} not logged: {type(e).__name__}: {redact(str(e))}", stacklevel=2
                )
                continue
            logged.append(name)
    return logged


def rollout_artifacts(client: MlflowClient, run_id: str) -> list[str]:
    """Artifact paths under ``rollouts/`` of a run (videos and point-cloud PNGs), sorted."""
    out: list[str] = []
    pending = [MEDIA_DIR]
    while pending:
        for item in client.list_artifacts(run_id, pending.pop()):
            if item.is_dir:
                pending.append(item.path)
            else:
                out.append(item.path)
    return sorted(out)
