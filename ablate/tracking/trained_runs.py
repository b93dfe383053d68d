"""A finished trained run named by a user (run id, run key prefix, checkpoint path), what it
stored (its identity, its final checkpoint), and an extra evaluation stored beside it.

The store's side of `ablate eval` (ablate.execution.reeval evaluates; this module finds and
stores), so that only tracking/ talks to MLflow.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import yaml

from ablate import vocab
from ablate.redact import redact

if TYPE_CHECKING:
    from mlflow.entities import Run

    from ablate.tracking.extra_evals import ExtraEval
    from ablate.tracking.tracker import Tracker

_RUN_ID = re.compile(r"[0-9a-f]{32}")
_KEY_PREFIX = re.compile(r"[0-9a-f]{4,64}")


class EvalTargetError(ValueError):
    """What `ablate eval` was pointed at is not a finished run of this store (exit code 2)."""


@dataclass(frozen=True)
class TrainedRun:
    run_id: str
    name: str
    experiment_id: str
    tags: dict[str, str] = field(default_factory=dict)

    @property
    def run_key(self) -> str:
        return self.tags[vocab.TAG_RUN_KEY]


def _trained(run: Run) -> TrainedRun:
    info = run.info
    return TrainedRun(info.run_id, info.run_name or "", info.experiment_id, dict(run.data.tags))


def find_run(tracker: Tracker, target: str) -> tuple[TrainedRun, Path | None]:
    """The finished trained run ``target`` names, and the checkpoint file it gave, if any."""
    path = Path(target)
    if path.is_file():
        for part in reversed(path.resolve().parts[:-1]):
            run = _by_id(tracker, part) if _RUN_ID.fullmatch(part) else None
            run = run or (
                _by_key(tracker, part, exact=True) if _KEY_PREFIX.fullmatch(part) else None
            )
            if run is not None:
                return run, path
        raise EvalTargetError(
            f"{target}: no folder of this checkpoint's path is a run key or MLflow run id of "
            f"{_uri(tracker)}; name the run instead (run key prefix or run id)"
        )
    if _RUN_ID.fullmatch(target) and (run := _by_id(tracker, target)) is not None:
        return run, None
    if _KEY_PREFIX.fullmatch(target) and (run := _by_key(tracker, target)) is not None:
        return run, None
    raise EvalTargetError(
        f"{target!r} is neither a checkpoint file, an MLflow run id nor the prefix of a "
        f"finished run's key in {_uri(tracker)} (see `ablate status SPEC`)"
    )


def _uri(tracker: Tracker) -> str:
    return redact(tracker.workdir.tracking_uri)


def _by_id(tracker: Tracker, run_id: str) -> TrainedRun | None:
    try:
        run = tracker.client.get_run(run_id)
    except Exception:  # MLflow's "not found" differs by store: no such run either way
        return None
    if run.data.tags.get(vocab.TAG_KIND) != vocab.KIND_RUN:
        raise EvalTargetError(f"MLflow run {run_id} is not a trained ablate run")
    if run.info.status != "FINISHED":
        raise EvalTargetError(f"run {run_id} is {run.info.status.lower()}, not finished")
    return _trained(run)


def _by_key(tracker: Tracker, prefix: str, exact: bool = False) -> TrainedRun | None:
    finished = tracker.finished_by_key()
    keys = sorted(k for k in finished if k == prefix or (not exact and k.startswith(prefix)))
    if len(keys) > 1:
        shown = ", ".join(k[:16] for k in keys[:6])
        raise EvalTargetError(f"run key prefix {prefix!r} is ambiguous: {shown}; give more of it")
    return _trained(finished[keys[0]]) if keys else None


def download_checkpoint(tracker: Tracker, run: TrainedRun, tmp: Path) -> Path:
    """The run's final checkpoint, from the run that trained it (a copied run holds none)."""
    origin = run.tags.get(vocab.TAG_SOURCE_RUN, run.run_id)
    try:
        folder = Path(
            tracker.client.download_artifacts(origin, vocab.ARTIFACT_CHECKPOINT_DIR, str(tmp))
        )
    except Exception as e:
        raise EvalTargetError(f"run {origin} has no checkpoint artifact ({e})") from None
    found = sorted(folder.glob("*.ckpt"))
    if not found:
        raise EvalTargetError(f"run {origin}: its checkpoint artifact holds no .ckpt file")
    return found[0]


def download_identity(tracker: Tracker, run: TrainedRun, tmp: Path) -> dict[str, Any]:
    """The run's resolved identity (``config.yaml``: what its run key hashes)."""
    local = tracker.client.download_artifacts(run.run_id, vocab.ARTIFACT_CONFIG, str(tmp))
    return dict(yaml.safe_load(Path(local).read_text()))


def store_extra_eval(
    tracker: Tracker,
    run: TrainedRun,
    extra: ExtraEval,
    rows: list[dict[str, Any]],
    cfg: Any,
    media: dict[str, str],
) -> None:
    """A FINISHED child run of ``run`` holding the evaluation (metrics at the checkpoint's
    epoch, episode rows, rollout videos); sets ``extra.run_id`` and ``extra.media``."""
    from ablate.tracking.rollouts import log_rollouts

    carried = (
        vocab.TAG_STUDY,
        vocab.TAG_VARIANT,
        vocab.TAG_AXIS,
        vocab.TAG_RUN_KEY,
        vocab.TAG_SEED,
        vocab.TAG_TASK,
    )
    tags = {t: run.tags[t] for t in carried if t in run.tags}
    tags |= {
        vocab.TAG_KIND: vocab.KIND_EXTRA_EVAL,
        "mlflow.parentRunId": run.run_id,
        vocab.TAG_EVAL_OF: run.run_id,
        vocab.TAG_EVAL_EPOCH: str(extra.epoch),
        vocab.TAG_EVAL_SEED: str(cfg.seed),
        vocab.TAG_EVAL_EPISODES: str(cfg.episodes),
    }
    name = f"{extra.name} eval@{extra.epoch} seed {cfg.seed} x{cfg.episodes}"
    created = tracker.client.create_run(run.experiment_id, run_name=name)
    extra.run_id = created.info.run_id
    tracker.set_tags(extra.run_id, tags)
    success = {t: k / n for t, (k, n) in extra.outcomes.items()}
    episodes = {t: n for t, (_, n) in extra.outcomes.items()}
    tracker.log_eval(extra.run_id, extra.epoch, success, episodes, rows)
    extra.media = log_rollouts(tracker.client, extra.run_id, media) if media else []
    tracker.client.set_terminated(extra.run_id, status="FINISHED")
