"""Populate a real MLflow sqlite store with ablate's own Tracker (the writer the report reads).

Shared by the results/report/reference/power tests: the studies are made up (any task names,
no training), but every run, metric, tag and episode record is written by ``Tracker`` exactly
as a trained study writes it, so the readers are tested against the real writer.
"""

from __future__ import annotations

import re
from collections.abc import Mapping, Sequence
from pathlib import Path

from ablate import vocab
from ablate.plan.runs import RunSpec
from ablate.spec.models import (
    BenchmarkSpec,
    DataSpec,
    EvalProtocol,
    Resources,
    StudySpec,
    VariantSpec,
)
from ablate.tracking.tracker import Tracker
from ablate.workdir import Workdir
from core_policy.config import PolicyConfig, TrainConfig

EVAL_SEED = 100_000


def store_uri(root: Path) -> str:
    return Workdir.resolve(root).tracking_uri


def episode_rows(epoch: int, task: str, success: float, episodes: int) -> list[dict]:
    """``episodes`` episode records with round(success x episodes) successes, the first ones."""
    wins = round(success * episodes)
    return [
        {"epoch": epoch, "task": task, "eval_seed": EVAL_SEED, "seed": EVAL_SEED + i,
         "success": i < wins, "steps": 10, "first_success_step": 5 if i < wins else None}
        for i in range(episodes)
    ]  # fmt: skip


class StudyWriter:
    """Writes one study through the Tracker: a parent run and child runs with evaluations."""

    def __init__(self, uri: str, root: Path, study: str):
        self.tracker = Tracker(Workdir.resolve(root))
        assert self.tracker.workdir.tracking_uri == uri
        self.study = study
        self.parent_id: str | None = None
        self.exp_id = self.tracker.experiment_id(study, create=True)
        self._count = 0

    def parent(
        self,
        baseline: str = "dp3",
        method: str = "ours",
        benchmark: str | None = None,
        rule: str | None = None,
        variants: Sequence[str] | None = None,
    ) -> str:
        # A published baseline ("DP3*") is no variant of the spec: declare only measured names.
        declared = variants or dict.fromkeys([baseline, method])
        names = [n for n in declared if re.fullmatch(r"[A-Za-z0-9][A-Za-z0-9_.\-]*", n)]
        spec = StudySpec(
            name=self.study, benchmark=BenchmarkSpec(name=benchmark or "metaworld"),
            tasks=("any",), seeds=(0,), variants=tuple(VariantSpec(name=n) for n in names),
            baseline=baseline, method=method, eval=EvalProtocol(checkpoint=rule or "last"),
        )  # fmt: skip
        _, self.parent_id = self.tracker.begin_study(spec)
        self.tracker.end_study(self.parent_id, "FINISHED")
        return self.parent_id

    def run(
        self,
        variant: str,
        axis: str,
        task: str,
        seed: int,
        evals: Mapping[str, Mapping[int, float]],
        episodes: int = 10,
        status: str = "FINISHED",
        params: int | None = None,
        episode_records: bool = True,
    ) -> str:
        """evals: task -> {epoch: success fraction}; task is a task name or vocab.MIXED.
        ``episode_records=False`` writes no episodes.json (a run that cannot be paired)."""
        if self.parent_id is None:
            self.parent()
        self._count += 1
        tasks = tuple(evals) if task == vocab.MIXED else (task,)
        run = RunSpec(
            study=self.study, variant=variant, axis=axis, task=task, tasks=tasks, seed=seed,
            benchmark=BenchmarkSpec(), data=DataSpec(), policy=PolicyConfig(),
            train=TrainConfig(), eval=EvalProtocol(), resources=Resources(),
            dataset_digest="made-up", run_key=f"{variant}-{task}-{seed}-{self._count}",
            params=params or 0,
        )  # fmt: skip
        run_id = self.tracker.start_run(self.exp_id, self.parent_id, run, None, attempt=1)
        if params is None:  # a run whose parameter count was never recorded
            self.tracker.client.delete_tag(run_id, vocab.TAG_PARAMS)
        epochs = sorted({e for curve in evals.values() for e in curve})
        for epoch in epochs:
            success = {t: curve[epoch] for t, curve in evals.items() if epoch in curve}
            rows = [r for t, v in success.items() for r in episode_rows(epoch, t, v, episodes)]
            rows = rows if episode_records else []
            self.tracker.log_eval(run_id, epoch, success, dict.fromkeys(success, episodes), rows)
        if status == "FINISHED":
            self.tracker.finish_run(run_id, None, 0)
        elif status != "RUNNING":
            self.tracker.fail_run(run_id, "made-up failure", status)
        return run_id


def write_planned(
    workdir: Workdir, spec: StudySpec, runs: Sequence[RunSpec], success: float
) -> None:
    """A finished `ablate run` of ``runs`` (planned from ``spec``) without training: the parent
    records the spec, each run gets the tags, params, config and evaluations a trained run gets
    (``success`` at every evaluated epoch, episodes on the spec's real eval seeds)."""
    tracker = Tracker(workdir)
    exp_id, parent_id = tracker.begin_study(spec)
    for run in runs:
        run_id = tracker.start_run(exp_id, parent_id, run, None, attempt=1)
        n = run.eval.episodes * len(run.eval.seeds)
        for epoch in run.eval.eval_epochs(run.train.epochs):
            rows = [
                {"epoch": epoch, "task": task, "eval_seed": s, "seed": s + i,
                 "success": i < round(success * run.eval.episodes), "steps": 10,
                 "first_success_step": None}
                for task in run.tasks for s in run.eval.seeds for i in range(run.eval.episodes)
            ]  # fmt: skip
            tasks = dict.fromkeys(run.tasks)
            tracker.log_eval(
                run_id, epoch, {t: success for t in tasks}, {t: n for t in tasks}, rows
            )
        tracker.finish_run(run_id, None, 0)
    tracker.end_study(parent_id, "FINISHED", 1.0)
