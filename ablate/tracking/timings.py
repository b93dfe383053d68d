"""Finished runs' logged times, for the cost estimate of ``ablate plan SPEC --design``.

The estimator (:mod:`ablate.design.throughput`) lives below tracking and never reads MLflow;
this module reads the store and hands it plain data: the run keys FINISHED anywhere in the
work directory (they cost nothing), and for each trained original (not a copy made for a
same-key run elsewhere) its ``time/train_s`` and ``time/eval_s`` with the identity it trained,
rebuilt from the run's params (the flattened identity the run key hashes). A fresh work
directory answers without importing MLflow.
"""

from __future__ import annotations

import json
from typing import Any

from ablate import vocab
from ablate.design.workload import MeasuredRun
from ablate.workdir import Workdir

TRAIN_S = f"{vocab.METRIC_PHASE_PREFIX}train_s"
EVAL_S = f"{vocab.METRIC_PHASE_PREFIX}eval_s"


def param_value(text: str) -> Any:
    """Inverse of ablate.tracking.tracker.flatten for one value: JSON for lists and numbers,
    Python's spelling of booleans and None, anything else a string."""
    if text in ("True", "False"):
        return text == "True"
    if text == "None":
        return None
    try:
        return json.loads(text)
    except ValueError:
        return text


def unflatten(params: dict[str, str]) -> dict[str, Any]:
    """{"policy.unet.down_dims": "[32, 64]"} -> {"policy": {"unet": {"down_dims": [32, 64]}}}."""
    out: dict[str, Any] = {}
    for key, text in params.items():
        *path, leaf = key.split(".")
        node = out
        for part in path:
            node = node.setdefault(part, {})
            if not isinstance(node, dict):
                break
        else:
            node[leaf] = param_value(text)
    return out


def finished_runs(wd: Workdir) -> tuple[set[str], list[MeasuredRun]]:
    """(run keys FINISHED in the store, timings of the trained originals among them)."""
    if not wd.store_exists:
        return set(), []
    from ablate.tracking.tracker import Tracker

    finished = Tracker(wd).finished_by_key()
    measured = []
    for key, run in finished.items():
        tags, metrics = run.data.tags, run.data.metrics
        if vocab.TAG_SOURCE_RUN in tags or TRAIN_S not in metrics:
            continue
        cpus = tags.get(vocab.TAG_CPUS)
        measured.append(
            MeasuredRun(
                run_key=key,
                identity=unflatten(dict(run.data.params)),
                train_s=float(metrics[TRAIN_S]),
                eval_s=float(metrics.get(EVAL_S, 0.0)),
                resumed_from_epoch=int(tags.get(vocab.TAG_RESUMED_FROM, 0) or 0),
                cpus=float(cpus) if cpus else None,
            )
        )
    return set(finished), measured
