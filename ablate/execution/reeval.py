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

import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ablate import vocab
from ablate.execution.worker import _row as episode_row  # the training evaluation's row
from ablate.tracking.extra_evals import ExtraEval
from ablate.tracking.tracker import Tracker
from ablate.tracking.trained_runs import (
    EvalTargetError,
    download_checkpoint,
    download_identity,
    find_run,
    store_extra_eval,
)
from ablate.workdir import Workdir


@dataclass(frozen=True)
class EvalRequest:
    episodes: int | None = None  # per task; default: the run's protocol
    eval_seed: int | None = None  # default: the protocol's first eval seed
    tasks: tuple[str, ...] = ()  # default: the tasks the run was evaluated on
    record: int = 0  # episodes per task rendered to video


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
    torch.set_num_threads(max(1, int(float(run.tags.get(vocab.TAG_CPUS, "1")))))
    with tempfile.TemporaryDirectory() as scratch:
        tmp = Path(scratch)
        ident = download_identity(tracker, run, tmp)
        ckpt = given or download_checkpoint(tracker, run, tmp)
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
            episodes=episodes,
            seed=seed,
            max_steps=int(protocol["max_steps"]),
            n_envs=min(int(protocol["n_envs"]), episodes),
        )
        extra = ExtraEval("", run.run_id, run.name, run.run_key, epoch, seed)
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
                    evaluator,
                    policy,
                    cfg,
                    task_id=trained.index(task) if embedded else None,
                    progress=progress,
                    observer=tape if request.record else None,
                )
            finally:
                evaluator.close()
            extra.outcomes[task] = (sum(r.success for r in records), len(records))
            rows += [episode_row(epoch, task, seed, r) for r in records]
            media.update({f"rollouts/{p}": str(media_dir / p) for p in tape.written})
        store_extra_eval(tracker, run, extra, rows, cfg, media)
    return extra


__all__ = ["EvalRequest", "EvalTargetError", "find_run", "reevaluate"]
