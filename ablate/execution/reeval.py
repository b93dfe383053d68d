"""`ablate eval RUN|CHECKPOINT`: evaluate a finished run's checkpoint again, on other episodes.

The target is a run key (or a unique prefix of one), an MLflow run id, or a checkpoint file
inside a run's folder (``runs/<key>/latest.ckpt``, or a downloaded MLflow artifact under
``<run id>/artifacts/checkpoint/``): the run supplies what the checkpoint alone does not, its
benchmark (with the camera options its point clouds were made with), tasks and episode length.
The evaluation runs here, in this process, through the same evaluator and seeded noise as a
training evaluation: with the study's own eval seed and episodes it reproduces the run's final
evaluation episode for episode.

Results are stored as an MLflow child run of the evaluated run (ablate.tracking.extra_evals),
never mixed into the study's report unless asked.
"""

from __future__ import annotations

import re
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml
from mlflow.entities import Run

from ablate import records as R
from ablate.execution.worker import _row as episode_row  # the training evaluation's row
from ablate.tracking.extra_evals import ExtraEval
from ablate.tracking.rollouts import log_rollouts
from ablate.tracking.tracker import Tracker
from ablate.workdir import Workdir

_RUN_ID = re.compile(r"[0-9a-f]{32}")
_KEY_PREFIX = re.compile(r"[0-9a-f]{4,64}")


class EvalTargetError(ValueError):
    """What `ablate eval` was pointed at is not a finished run of this store (exit code 2)."""


@dataclass(frozen=True)
class EvalRequest:
    episodes: int | None = None  # per task; default: the run's protocol
    eval_seed: int | None = None  # default: the protocol's first eval seed
    tasks: tuple[str, ...] = ()  # default: the tasks the run was evaluated on
    record: int = 0  # episodes per task rendered to video


def find_run(tracker: Tracker, target: str) -> tuple[Run, Path | None]:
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
            f"{redact_uri(tracker)}; name the run instead (run key prefix or run id)"
        )
    if _RUN_ID.fullmatch(target) and (run := _by_id(tracker, target)) is not None:
        return run, None
    if _KEY_PREFIX.fullmatch(target) and (run := _by_key(tracker, target)) is not None:
        return run, None
    raise EvalTargetError(
        f"{target!r} is neither a checkpoint file, an MLflow run id nor the prefix of a "
        f"finished run's key in {redact_uri(tracker)} (see `ablate status SPEC`)"
    )


def redact_uri(tracker: Tracker) -> str:
    from ablate.redact import redact

    return redact(tracker.workdir.tracking_uri)


def _by_id(tracker: Tracker, run_id: str) -> Run | None:
    try:
        run = tracker.client.get_run(run_id)
    except Exception:  # MLflow's "not found" differs by store: no such run either way
        return None
    if run.data.tags.get(R.TAG_KIND) != R.KIND_RUN:
        raise EvalTargetError(f"MLflow run {run_id} is not a trained ablate run")
    if run.info.status != "FINISHED":
        raise EvalTargetError(f"run {run_id} is {run.info.status.lower()}, not finished")
    return run


def _by_key(tracker: Tracker, prefix: str, exact: bool = False) -> Run | None:
    finished = tracker.finished_by_key()
    keys = sorted(k for k in finished if k == prefix or (not exact and k.startswith(prefix)))
    if len(keys) > 1:
        shown = ", ".join(k[:16] for k in keys[:6])
        raise EvalTargetError(f"run key prefix {prefix!r} is ambiguous: {shown}; give more of it")
    return finished[keys[0]] if keys else None


def _checkpoint(tracker: Tracker, run: Run, tmp: Path) -> Path:
    """The run's final checkpoint, from the run that trained it (a copied run holds none)."""
    origin = run.data.tags.get(R.TAG_SOURCE_RUN, run.info.run_id)
    try:
        folder = Path(
            tracker.client.download_artifacts(origin, R.ARTIFACT_CHECKPOINT_DIR, str(tmp))
        )
    except Exception as e:
        raise EvalTargetError(f"run {origin} has no checkpoint artifact ({e})") from None
    found = sorted(folder.glob("*.ckpt"))
    if not found:
        raise EvalTargetError(f"run {origin}: its checkpoint artifact holds no .ckpt file")
    return found[0]


def _identity(tracker: Tracker, run: Run, tmp: Path) -> dict[str, Any]:
    local = tracker.client.download_artifacts(run.info.run_id, R.ARTIFACT_CONFIG, str(tmp))
    return dict(yaml.safe_load(Path(local).read_text()))


def reevaluate(
    workdir: Workdir, target: str, request: EvalRequest, progress: bool = False
) -> ExtraEval:
    """Evaluate ``target``'s checkpoint as ``request`` says and store it as a child run."""
    from core_policy.checkpoint import load_checkpoint_state
    from core_policy.config import EvalConfig
    from core_policy.envs import get_benchmark
    from core_policy.evaluate import evaluate
    from core_policy.record import EpisodeRecorder
    from core_policy.train import load_policy

    if not workdir.store_exists:
        raise EvalTargetError(f"no tracking store in {workdir.root}: nothing was trained here")
    import torch

    tracker = Tracker(workdir)
    run, given = find_run(tracker, target)
    # the threads the run trained and evaluated with: more oversubscribes a busy machine
    torch.set_num_threads(max(1, int(float(run.data.tags.get(R.TAG_CPUS, "1")))))
    with tempfile.TemporaryDirectory() as scratch:
        tmp = Path(scratch)
        ident = _identity(tracker, run, tmp)
        ckpt = given or _checkpoint(tracker, run, tmp)
        try:
            epoch = int(load_checkpoint_state(ckpt)["epoch"])
            policy = load_policy(ckpt)
        except Exception as e:
            raise EvalTargetError(
                f"{ckpt}: not a readable checkpoint ({type(e).__name__}: {e})"
            ) from None
        bench = get_benchmark(ident["benchmark"]["name"], **ident["benchmark"].get("options", {}))
        trained = list(ident["tasks"])
        tasks = list(request.tasks) or trained
        try:
            bench.check_tasks(tasks)
        except ValueError as e:
            raise EvalTargetError(f"--tasks: {e}") from None
        embedded = policy.cfg.task_embedding.n_tasks > 0
        if embedded and (unknown := [t for t in tasks if t not in trained]):
            raise EvalTargetError(
                f"--tasks {unknown}: this mixed policy's task embedding knows only {trained}"
            )
        protocol = ident["eval"]
        episodes = request.episodes or int(protocol["episodes"])
        seed = protocol["seeds"][0] if request.eval_seed is None else request.eval_seed
        cfg = EvalConfig(
            episodes=episodes, seed=seed, max_steps=int(protocol["max_steps"]),
            n_envs=min(int(protocol["n_envs"]), episodes),
        )  # fmt: skip
        key = run.data.tags[R.TAG_RUN_KEY]
        extra = ExtraEval("", run.info.run_id, run.info.run_name or "", key, epoch, seed)
        rows: list[dict[str, Any]] = []
        media_dir = tmp / "media"
        media: dict[str, str] = {}
        for task in tasks:
            evaluator = bench.make_evaluator(task)
            if evaluator is None:
                raise EvalTargetError(f"benchmark {bench.name!r} has no simulator to evaluate on")
            tape = EpisodeRecorder(task, request.record, media_dir, prefix="eval-")
            try:
                records = evaluate(
                    evaluator, policy, cfg, task_id=trained.index(task) if embedded else None,
                    progress=progress, observer=tape if request.record else None,
                )  # fmt: skip
            finally:
                evaluator.close()
            extra.outcomes[task] = (sum(r.success for r in records), len(records))
            rows += [episode_row(epoch, task, seed, r) for r in records]
            media.update({f"rollouts/{p}": str(media_dir / p) for p in tape.written})
        extra.run_id = _store(tracker, run, extra, rows, cfg)
        extra.media = log_rollouts(tracker.client, extra.run_id, media) if media else []
        tracker.client.set_terminated(extra.run_id, status="FINISHED")
    return extra


def _store(
    tracker: Tracker, run: Run, extra: ExtraEval, rows: list[dict[str, Any]], cfg: Any
) -> str:
    """A child run of ``run`` holding the evaluation (metrics at the checkpoint's epoch)."""
    carried = (R.TAG_STUDY, R.TAG_VARIANT, R.TAG_AXIS, R.TAG_RUN_KEY, R.TAG_SEED, R.TAG_TASK)
    tags = {t: run.data.tags[t] for t in carried if t in run.data.tags}
    tags |= {
        R.TAG_KIND: R.KIND_EXTRA_EVAL, "mlflow.parentRunId": run.info.run_id,
        R.TAG_EVAL_OF: run.info.run_id, R.TAG_EVAL_EPOCH: str(extra.epoch),
        R.TAG_EVAL_SEED: str(cfg.seed), R.TAG_EVAL_EPISODES: str(cfg.episodes),
    }  # fmt: skip
    name = f"{extra.name} eval@{extra.epoch} seed {cfg.seed} x{cfg.episodes}"
    created = tracker.client.create_run(run.info.experiment_id, run_name=name)
    run_id = created.info.run_id
    tracker.set_tags(run_id, tags)
    success = {t: k / n for t, (k, n) in extra.outcomes.items()}
    tracker.log_eval(
        run_id, extra.epoch, success, {t: n for t, (_, n) in extra.outcomes.items()}, rows
    )
    return run_id


__all__ = ["EvalRequest", "EvalTargetError", "find_run", "reevaluate"]
