"""The code that runs remotely: train one RunSpec with periodic evaluation, streaming events.

``run_one`` knows nothing of Ray or MLflow. It reports through an ``emit`` callback (the
scheduler forwards events to the driver, the only MLflow writer) and keeps a small journal of
those events in the run directory, next to the checkpoint. The checkpoint of an
evaluated epoch is written before its evaluation: after an interruption the journal holds every
event up to the checkpoint except, perhaps, that evaluation; the resumed attempt replays them
first, evaluates the checkpoint's epoch if its evaluation is missing (only that: not the epochs
since the previous checkpoint), and the driver, which keeps the first value per (metric, step),
ends up with exactly one complete history.
"""

from __future__ import annotations

import functools
import logging
import os
import socket
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ablate.code_identity import run_environment
from ablate.execution.evaluators import POOL, Key, evaluator_key
from ablate.execution.journal import Journal
from ablate.execution.lease import RunBusyError
from ablate.execution.mechanism import MechanismProbe
from ablate.execution.rollouts import publish, recorder, records_at
from ablate.execution.run_state import node_cache, open_run_state
from ablate.plan.runs import RunSpec

__all__ = ["EPOCH_HOOKS", "Journal", "RunBusyError", "RunResult", "run_one"]

Event = dict[str, Any]
Emit = Callable[[Event], None]
# Called as hook(run, epoch) at the end of every trained epoch, before its evaluation. Nothing in
# ablate registers one: it is the seam through which tests inject faults (tests/ablate/faults.py
# installs a hook into Ray worker processes with Ray's ``worker_process_setup_hook``).
EpochHook = Callable[[RunSpec, int], None]
EPOCH_HOOKS: list[EpochHook] = []


@dataclass
class RunResult:
    run_key: str
    epochs: int
    metrics: dict[str, float]
    checkpoint: str | None
    resumed_from_epoch: int
    duration_s: float
    host: str = field(default_factory=socket.gethostname)
    phase_s: dict[str, float] = field(default_factory=dict)  # seconds per phase (see Phases)
    # Seconds of every attempt of this run, this one last (earlier ones from the journal).
    attempt_s: list[float] = field(default_factory=list)


def run_device(gpus: float) -> str:
    """The torch device of a run that asked Ray for ``gpus`` (a fraction: a share of one GPU).

    Ray makes the GPU it granted the task's only visible one (``CUDA_VISIBLE_DEVICES``), so
    two runs of ``gpus: 0.5`` on one GPU both train on "cuda". A GPU request on a node where
    torch sees none (a CPU-only torch build, a node that declared GPUs it lacks) is an error
    naming the node, not a silent CPU run taking far longer than planned.
    """
    if gpus <= 0:
        return "cpu"
    import torch

    if not torch.cuda.is_available():
        visible = os.environ.get("CUDA_VISIBLE_DEVICES")
        raise RuntimeError(
            f"resources.gpus={gpus:g} but torch sees no CUDA device on {socket.gethostname()} "
            f"(CUDA_VISIBLE_DEVICES={visible!r}, torch {torch.__version__})"
        )
    return "cuda"


def run_one(
    run: RunSpec,
    *,
    run_dir: Path | str,
    cache_dir: Path,
    emit: Emit | None = None,
    cpus: int = 1,
    device: str = "cpu",
) -> RunResult:
    """Train and evaluate ``run``; resume from ``run_dir/latest.ckpt`` when present.

    ``run_dir`` is the run's state in storage: a local path, or a URI such as
    ``s3://bucket/dir/runs/<key>`` (see :mod:`ablate.execution.run_state`); the returned
    checkpoint is then that storage copy's URI, which the driver reads to log it.
    """
    import torch

    from core_policy.config import TrainConfig
    from core_policy.envs import get_benchmark
    from core_policy.train import train

    started = time.time()
    send = emit or (lambda event: None)
    send(
        {
            "type": "started",
            "run_key": run.run_key,
            "host": socket.gethostname(),
            "t": started,
            "environment": run_environment(),
        }
    )
    torch.set_num_threads(max(1, cpus))
    train_cfg = TrainConfig.model_validate({**run.train.model_dump(), "num_threads": max(1, cpus)})
    bench = get_benchmark(run.benchmark.name, **run.benchmark.options)
    phases = Phases()
    with open_run_state(str(run_dir)) as state:
        if state.recovery is not None:  # a damaged checkpoint: said in the log and as a tag
            logging.getLogger(__name__).warning("run %s: %s", run.run_key, state.recovery)
            send({"type": "recovered", "run_key": run.run_key, "note": state.recovery})
        with phases.timed("demos"):
            dataset = bench.make_dataset(
                list(run.tasks),
                run.data.demos,
                run.data.seed,
                node_cache(cache_dir),
                progress=False,
            )
        evaluation = _Evaluation(run, bench, state, last_epoch=train_cfg.epochs)
        evaluation.probe = MechanismProbe(run.policy, train_cfg, dataset.path, run.seed)
        journal = Journal(state.journal_path)
        earlier = journal.begin_attempt(started)
        session = _Session(run, journal, send, evaluation, synced=state.sync_journal)
        session.eval_epochs = set(run.eval.eval_epochs(train_cfg.epochs))
        session.phases = phases
        succeeded = False
        try:
            result = train(
                run.policy,
                train_cfg,
                dataset.path,
                checkpoint_dir=state.dir,
                log=session.log,
                on_epoch_end=session.on_epoch_end,
                device=device,
                checkpoint_every=run.eval.every_epochs,
                on_checkpoint=state.on_checkpoint,
                record_checkpoint=state.record_checkpoint,
                on_resume=session.on_resume,
            )
            succeeded = True
        finally:
            session.evaluator.close(succeeded)
        session.finish(result.resumed_from_epoch)
        checkpoint = state.checkpoint_url(result.checkpoint)
    duration = time.time() - started
    phases.seconds["train"] = max(0.0, duration - sum(phases.seconds.values()))
    return RunResult(
        run_key=run.run_key,
        epochs=result.epochs,
        metrics=dict(result.metrics),
        checkpoint=checkpoint,
        resumed_from_epoch=result.resumed_from_epoch,
        duration_s=duration,
        phase_s=dict(phases.seconds),
        attempt_s=[*earlier, duration],
    )


@dataclass
class Phases:
    """Seconds a run spent per phase: demos (cache or generation), eval, train (the rest:
    data loading, optimisation, checkpoints). Reported with the result, logged as metrics."""

    seconds: dict[str, float] = field(default_factory=dict)

    @contextmanager
    def timed(self, phase: str) -> Iterator[None]:
        t0 = time.perf_counter()
        try:
            yield
        finally:
            self.seconds[phase] = self.seconds.get(phase, 0.0) + time.perf_counter() - t0


class _Session:
    """One attempt's event stream: journal + send, and the replay of a resumed attempt.

    The first training step tells where training starts: the epochs before it were done by an
    earlier attempt, so their journal events are replayed (marked) before anything new.
    """

    def __init__(
        self,
        run: RunSpec,
        journal: Journal,
        send: Emit,
        evaluator: _Evaluation,
        synced: Callable[[], None] = lambda: None,
    ) -> None:
        self.run, self.journal, self.send, self.evaluator = run, journal, send, evaluator
        self.synced = synced  # makes the journal durable in storage (object stores)
        self.resumed: int | None = None
        self.eval_epochs: set[int] = set()
        self.phases = Phases()

    def record(self, event: Event) -> None:
        self.journal.append(event)
        self.send(event)

    def replay(self, resumed: int) -> list[Event]:
        """Send the journal's events up to epoch ``resumed`` again (once); the events sent."""
        if self.resumed is not None:
            return []
        self.resumed = resumed
        events = self.journal.keep_until(resumed)
        for event in events:
            self.send({**event, "replayed": True, "resumed_from": resumed})
        return events

    def log(self, metrics: dict[str, float], step: int) -> None:
        if self.resumed is None:
            self.replay(step - 1)
        event = {"type": "train", "run_key": self.run.run_key, "step": step, "metrics": metrics}
        self.record({**event, "resumed_from": self.resumed, "t": time.time()})

    def on_epoch_end(self, epoch: int, policy: Any) -> dict[str, float] | None:
        for hook in EPOCH_HOOKS:
            hook(self.run, epoch)
        return self._evaluate(epoch, policy)

    def on_resume(self, epoch: int, policy: Any) -> dict[str, float] | None:
        """Resumed from the checkpoint of ``epoch``: replay the journal up to it, and evaluate
        ``epoch`` if it is evaluated and the journal holds no evaluation of it (the checkpoint
        is written before the evaluation, which the interrupted attempt did not finish)."""
        replayed = self.replay(epoch)
        done = any(e.get("type") == "eval" and e.get("step") == epoch for e in replayed)
        return None if done else self._evaluate(epoch, policy)

    def _evaluate(self, epoch: int, policy: Any) -> dict[str, float] | None:
        if epoch not in self.eval_epochs:
            return None
        with self.phases.timed("eval"):
            event = self.evaluator(epoch, policy)
        if event is None:
            return None
        self.record({**event, "t": time.time()})
        self.synced()
        return {"success": event["mean"]}

    def finish(self, resumed_from_epoch: int) -> None:
        if self.resumed is None:  # the checkpoint was already final: nothing left to train
            self.replay(resumed_from_epoch)


class _Evaluation:
    """Per-task success of the EMA policy at one epoch, over every eval seed of the protocol.

    Its evaluators come from, and go back to, the process's EvaluatorPool (envs outlive a run).
    """

    def __init__(self, run: RunSpec, bench: Any, state: Any = None, last_epoch: int = 0) -> None:
        self.run = run
        self.bench = bench
        self.evaluators: dict[str, Any] = {}
        self.state, self.last_epoch = state, last_epoch  # where rollout media go; final epoch
        self.probe: MechanismProbe | None = None  # what each part does (metrics only)

    def _key(self, task: str) -> Key:
        return evaluator_key(self.run.benchmark.name, dict(self.run.benchmark.options), task)

    def __call__(self, epoch: int, policy: Any) -> Event | None:
        success: dict[str, float] = {}
        episodes: dict[str, int] = {}
        rows: list[dict[str, Any]] = []
        media: dict[str, str] = {}
        record = self.state is not None and records_at(self.run.eval.record, epoch, self.last_epoch)
        for task_id, task in enumerate(self.run.tasks):
            if task not in self.evaluators:
                build = functools.partial(self.bench.make_evaluator, task)
                self.evaluators[task] = POOL.take(self._key(task), build)
            env = self.evaluators[task]
            if env is None:  # dataset-only benchmark: train without success metrics
                continue
            from core_policy.evaluate import evaluate

            records = []
            for i, cfg in enumerate(self.run.eval.configs()):
                tid = task_id if self.run.policy.task_embedding.n_tasks else None
                n = self.run.eval.record.episodes if record and i == 0 else 0
                tape = recorder(task, n, self.state.dir, epoch) if n else None
                for r in evaluate(env, policy, cfg, task_id=tid, observer=tape):
                    records.append(r)
                    rows.append(_row(epoch, task, cfg.seed, r))
                if tape is not None and tape.written:
                    st = self.state
                    media.update(publish(st.location, st.dir, tape.written, st.remote))
            episodes[task] = len(records)
            success[task] = sum(bool(r.success) for r in records) / max(1, len(records))
        if not success:
            return None
        mean = sum(success.values()) / len(success)
        mechanism = self.probe(policy) if self.probe is not None else {}
        return {
            "type": "eval",
            "run_key": self.run.run_key,
            "step": epoch,
            "success": success,
            "episodes": episodes,
            "mean": mean,
            "rows": rows,
            **({"media": media} if media else {}),
            **({"mechanism": mechanism} if mechanism else {}),
        }

    def close(self, succeeded: bool) -> None:
        """Pool the evaluators for the next run after a success; close them after a failure."""
        POOL.release({self._key(task): ev for task, ev in self.evaluators.items()}, keep=succeeded)


def _row(epoch: int, task: str, eval_seed: int, record: Any) -> dict[str, Any]:
    first = getattr(record, "first_success_step", None)
    return {
        "epoch": epoch,
        "task": task,
        "eval_seed": eval_seed,
        "seed": int(record.seed),
        "success": bool(record.success),
        "steps": int(record.steps),
        "first_success_step": None if first is None else int(first),
    }
