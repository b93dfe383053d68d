"""Every trained run of a store by run key, and whether the store holds a copy of a checkpoint.

What `ablate gc` needs from the tracking store, behind tracking's door: it decides what a work
directory may delete from the runs' statuses and from whether a FINISHED run keeps a byte-for-
byte copy of a local checkpoint as an artifact.
"""

from __future__ import annotations

import tempfile
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

from ablate import vocab


@dataclass(frozen=True)
class IndexedRun:
    run_id: str
    run_key: str
    status: str  # FINISHED | RUNNING | FAILED | KILLED | SCHEDULED
    study: str | None


def runs_by_key(tracking_uri: str) -> dict[str, list[IndexedRun]]:
    """Every ablate run in the store (all studies), by run key."""
    from mlflow.tracking import MlflowClient

    from ablate.tracking import store

    client = MlflowClient(tracking_uri=tracking_uri)
    out: dict[str, list[IndexedRun]] = {}
    for run in store.search_all_runs(client, f"tags.`{vocab.TAG_KIND}` = '{vocab.KIND_RUN}'"):
        tags = run.data.tags
        key = tags.get(vocab.TAG_RUN_KEY, "")
        indexed = IndexedRun(run.info.run_id, key, run.info.status, tags.get(vocab.TAG_STUDY))
        out.setdefault(key, []).append(indexed)
    return out


def stored_copy_of(
    tracking_uri: str, runs: Sequence[IndexedRun], local: Path, sha256: Callable[[Path], str]
) -> str | None:
    """Which FINISHED run of ``runs`` holds ``local`` as a checkpoint artifact (same size, then
    the same ``sha256``): "run <id8>, sha256 <12>", or None."""
    from mlflow.tracking import MlflowClient

    size, digest = local.stat().st_size, None
    client = MlflowClient(tracking_uri=tracking_uri)
    for run in (r for r in runs if r.status == "FINISHED"):
        for art in client.list_artifacts(run.run_id, vocab.ARTIFACT_CHECKPOINT_DIR):
            if art.is_dir or art.file_size != size:
                continue
            digest = digest or sha256(local)
            with tempfile.TemporaryDirectory() as tmp:
                copy = Path(client.download_artifacts(run.run_id, art.path, tmp))
                if sha256(copy) == digest:
                    return f"run {run.run_id[:8]}, sha256 {digest[:12]}"
    return None
