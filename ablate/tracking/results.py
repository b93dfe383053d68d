"""Tracked runs of a study -> one tidy table: the only place that reads results from MLflow.

Runs are found by the ``ablate.*`` tags of ``ablate.vocab`` (never by experiment or run
names), so a study is readable wherever the tracker put it. Evaluations come from the per-task
metrics ``eval/success/{task}`` (step = epoch) with their episode counts; a mixed-training run
(task tag ``mixed``) carries one such metric per task it was evaluated on.
"""

from __future__ import annotations

import json
import tempfile
from collections.abc import Callable, Iterable, Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pandas as pd
from mlflow.entities import Run
from mlflow.tracking import MlflowClient

from ablate import vocab
from ablate.rules import UnknownStudyError
from ablate.tracking import store as store

TASK_PREFIX = vocab.METRIC_TASK_SUCCESS.format(task="")
TIDY_COLUMNS = vocab.TIDY_COLUMNS
PUBLISHED_SUFFIX = " (published)"


@dataclass
class StudyInfo:
    """What the study's parent run says about how to present it (all optional)."""

    name: str
    parent_run_id: str | None = None
    baseline: str | None = None
    method: str | None = None
    benchmark: str | None = None
    checkpoint_rule: str | None = None
    variant_order: list[str] = field(default_factory=list)
    # Categories named by imported reference CSVs (task -> category).
    reference_categories: dict[str, str] = field(default_factory=dict)
    tags: dict[str, str] = field(default_factory=dict)  # the parent run's tags


def label_of(variant: str, imported: bool) -> str:
    """Column label: published numbers never share a column name with measured ones."""
    return f"{variant}{PUBLISHED_SUFFIX}" if imported else variant


def quote(value: str) -> str:
    """A string literal for an MLflow filter."""
    return "'" + value.replace("'", "\\'") + "'"


def list_studies(tracking_uri: str) -> list[str]:
    """Names of every study that has at least one ablate-tagged run."""
    runs = store.search_all_runs(MlflowClient(tracking_uri), f"tags.`{vocab.TAG_STUDY}` LIKE '%'")
    return sorted({r.data.tags[vocab.TAG_STUDY] for r in runs})


def _study_runs(client: MlflowClient, study: str) -> list[Run]:
    return store.search_all_runs(client, f"tags.`{vocab.TAG_STUDY}` = {quote(study)}")


def load_study_info(tracking_uri: str, study: str) -> StudyInfo:
    """Read the study's parent run (kind 'study'; the latest if several) and reference tags.

    Raises UnknownStudyError (listing the studies found) when no run has this study tag.
    """
    runs = _study_runs(MlflowClient(tracking_uri), study)
    if not runs:
        raise UnknownStudyError(study, list_studies(tracking_uri))
    info = StudyInfo(study)
    for run in runs:
        tags = run.data.tags
        if tags.get(vocab.TAG_KIND) == vocab.KIND_REFERENCE and tags.get(vocab.TAG_CATEGORIES):
            cats = json.loads(tags[vocab.TAG_CATEGORIES])
            info.reference_categories |= {t: c for t, c in cats.items() if c}
    parents = [r for r in runs if r.data.tags.get(vocab.TAG_KIND) == vocab.KIND_STUDY]
    if parents:
        tags = parents[-1].data.tags
        info.parent_run_id = parents[-1].info.run_id
        info.tags = dict(tags)
        info.baseline = tags.get(vocab.TAG_BASELINE) or None
        info.method = tags.get(vocab.TAG_METHOD) or None
        info.benchmark = tags.get(vocab.TAG_BENCHMARK) or None
        info.checkpoint_rule = tags.get(vocab.TAG_CHECKPOINT_RULE) or None
        if tags.get(vocab.TAG_VARIANTS):
            info.variant_order = list(json.loads(tags[vocab.TAG_VARIANTS]))
    return info


def load_recorded_spec_text(tracking_uri: str, parent_run_id: str | None) -> str | None:
    """The merged spec the study's latest `ablate run` recorded on its parent (``spec.yaml``),
    or None for a study without one (imported only, or run before specs were recorded)."""
    if parent_run_id is None:
        return None
    client = MlflowClient(tracking_uri)
    if vocab.ARTIFACT_SPEC not in {a.path for a in client.list_artifacts(parent_run_id)}:
        return None
    with tempfile.TemporaryDirectory() as tmp:
        local = client.download_artifacts(parent_run_id, vocab.ARTIFACT_SPEC, tmp)
        return Path(local).read_text(encoding="utf-8")


def _history(client: MlflowClient, run_id: str, key: str) -> dict[int, float]:
    """step -> value; a step logged twice (e.g. re-evaluated after a resume) keeps the latest."""
    points = sorted(client.get_metric_history(run_id, key), key=lambda m: (m.step, m.timestamp))
    return {int(m.step): float(m.value) for m in points}


def eval_points(
    task_tag: str, metric_keys: Iterable[str], history: Callable[[str], dict[int, float]]
) -> list[vocab.EvalPoint]:
    """A run's evaluations from its metrics: ``eval/success/<task>`` per task (step = epoch) with
    ``eval/episodes/<task>``; a single-task run that logged only ``eval/success`` counts for
    its task. ``history(key)`` gives step -> value (the latest value of a step)."""
    keys = [k for k in metric_keys if k.startswith(TASK_PREFIX)]
    tasks = [k[len(TASK_PREFIX) :] for k in keys]
    if not keys and task_tag != vocab.MIXED and vocab.METRIC_SUCCESS in metric_keys:
        # A single-task run that logged only the overall success metric.
        keys, tasks = [vocab.METRIC_SUCCESS], [task_tag]
    points = []
    for key, task in zip(keys, tasks, strict=True):
        success = history(key)
        episodes = history(vocab.METRIC_TASK_EPISODES.format(task=task))
        points += [
            vocab.EvalPoint(epoch=e, task=task, success=v, episodes=int(episodes.get(e, 0)))
            for e, v in sorted(success.items())
        ]
    return points


def _evals(client: MlflowClient, run: Run) -> list[vocab.EvalPoint]:
    return eval_points(
        run.data.tags.get(vocab.TAG_TASK, vocab.MIXED),
        list(run.data.metrics),
        lambda key: _history(client, run.info.run_id, key),
    )


def _record(client: MlflowClient, run: Run) -> vocab.RunRecord:
    tags = run.data.tags
    params = tags.get(vocab.TAG_PARAMS)
    return vocab.RunRecord(
        study=tags[vocab.TAG_STUDY],
        variant=tags.get(vocab.TAG_VARIANT, run.info.run_name or run.info.run_id),
        axis=tags.get(vocab.TAG_AXIS, ""),
        task=tags.get(vocab.TAG_TASK, vocab.MIXED),
        seed=int(tags.get(vocab.TAG_SEED, 0)),
        run_key=tags.get(vocab.TAG_RUN_KEY, run.info.run_id),
        status=run.info.status,
        params=int(float(params)) if params else None,
        evals=_evals(client, run),
        imported=tags.get(vocab.TAG_IMPORTED) == "true"
        or tags.get(vocab.TAG_KIND) == vocab.KIND_REFERENCE,
        mlflow_run_id=run.info.run_id,
        artifact_uri=run.info.artifact_uri,
        tags=dict(tags),
        metrics=dict(run.data.metrics),
        config=dict(run.data.params),
        start_time=run.info.start_time,
        end_time=run.info.end_time,
        name=run.info.run_name,
    )


def load_study_runs(
    tracking_uri: str, study: str, all_attempts: bool = False
) -> list[vocab.RunRecord]:
    """Every trained ('run') and imported ('reference') run of a study, oldest first.

    By default only one attempt per (variant, axis, task, seed, imported) is kept: the latest
    FINISHED one, else the latest of any status. A retried failure or a re-run after a code
    change (new run key) would otherwise count the same seed twice.
    """
    client = MlflowClient(tracking_uri)
    runs = [
        r
        for r in _study_runs(client, study)
        if r.data.tags.get(vocab.TAG_KIND) in (vocab.KIND_RUN, vocab.KIND_REFERENCE)
    ]
    records = [_record(client, r) for r in runs]
    return records if all_attempts else latest_attempts(records)


def latest_attempts(records: Iterable[vocab.RunRecord]) -> list[vocab.RunRecord]:
    """Keep one run per identity (see load_study_runs); input order is taken as age order.

    The identity leaves the run key out on purpose, so that a retried seed never counts twice;
    which configuration the kept run has is the caller's business: `ablate report` first keeps
    only the run keys its spec plans (ablate.report.scope), so this never picks between configs.
    """
    chosen: dict[tuple, vocab.RunRecord] = {}
    for rec in records:
        key = (rec.variant, rec.axis, rec.task, rec.seed, rec.imported)
        old = chosen.get(key)
        if old is None or rec.status == "FINISHED" or old.status != "FINISHED":
            chosen[key] = rec
    kept = {id(r) for r in chosen.values()}
    return [r for r in records if id(r) in kept]


def tidy_table(
    records: Iterable[vocab.RunRecord], categories: Mapping[str, str] | None = None
) -> pd.DataFrame:
    """One row per run x task x evaluated epoch; success is a fraction in [0, 1].

    Runs without evaluations contribute no rows; the report finds them in the records.
    ``label`` is the table column: the variant, with ' (published)' for imported numbers.
    """
    categories = categories or {}
    rows = [
        {
            "study": rec.study,
            "variant": rec.variant,
            "label": label_of(rec.variant, rec.imported),
            "axis": rec.axis,
            "task": ev.task,
            "category": categories.get(ev.task, "All"),
            "seed": rec.seed,
            "epoch": ev.epoch,
            "success": ev.success,
            "episodes": ev.episodes,
            "params": rec.params,
            "run_key": rec.run_key,
            "imported": rec.imported,
            "status": rec.status,
            "run_id": rec.mlflow_run_id or rec.run_key,
        }
        for rec in records
        for ev in rec.evals
    ]
    return pd.DataFrame(rows, columns=TIDY_COLUMNS)


def study_tasks(records: Iterable[vocab.RunRecord]) -> list[str]:
    """Every task the study evaluated or scheduled a single-task run for, in first-seen order."""
    tasks: list[str] = []
    for rec in records:
        if rec.task != vocab.MIXED:
            tasks.append(rec.task)
        tasks += [ev.task for ev in rec.evals]
    return list(dict.fromkeys(tasks))


# (run id, task, epoch) -> {(eval seed, env seed): success}
EpisodeOutcomes = dict[tuple[str, str, int], dict[tuple[int, int], bool]]


class RunArtifacts:
    """One run's artifact store, resolved once.

    ``client.list_artifacts(run_id, ...)`` and ``client.download_artifacts(run_id, ...)`` go
    through a ``runs:/`` URI: every call looks the run up again and searches its logged
    models (three queries). A report reads every run's episode tables, so it resolves the
    run's artifact location once and reads from that repository directly.
    """

    def __init__(self, client: MlflowClient, run_id: str, uri: str | None = None) -> None:
        """``uri``: the run's ``info.artifact_uri`` when the caller has it (else looked up)."""
        from mlflow.store.artifact.artifact_repository_registry import get_artifact_repository

        uri = uri or client.get_run(run_id).info.artifact_uri
        self.repo = get_artifact_repository(uri, tracking_uri=client.tracking_uri)

    def episode_tables(self) -> list[str]:
        """The run's episode tables, oldest layout first: the single ``episodes.json`` of runs
        logged before per-evaluation tables, then ``episodes/<epoch>.json`` by epoch; [] if
        none."""
        listed = {a.path: a for a in self.repo.list_artifacts()}
        names = [vocab.ARTIFACT_EPISODES] if vocab.ARTIFACT_EPISODES in listed else []
        folder = listed.get(vocab.ARTIFACT_EPISODES_DIR)
        if folder is not None and folder.is_dir:
            tables = [
                a.path
                for a in self.repo.list_artifacts(vocab.ARTIFACT_EPISODES_DIR)
                if not a.is_dir and a.path.endswith(".json")
            ]
            names += sorted(tables, key=_epoch_of)
        return names

    def download(self, name: str, dest: str | Path) -> Path:
        Path(dest).mkdir(parents=True, exist_ok=True)
        return Path(self.repo.download_artifacts(name, str(dest)))


def _epoch_of(path: str) -> tuple[int, str]:
    stem = Path(path).stem
    return (int(stem), stem) if stem.isdigit() else (-1, stem)


def read_episode_rows(
    client: MlflowClient, run_id: str, dest: str | Path, artifact_uri: str | None = None
) -> Iterator[dict[str, Any]]:
    """Every episode row the run logged (both layouts, see :meth:`RunArtifacts.episode_tables`), one
    table in memory at a time; ``dest`` is a scratch folder for the downloads."""
    artifacts = RunArtifacts(client, run_id, artifact_uri)
    for name in artifacts.episode_tables():
        local = artifacts.download(name, dest)
        table = json.loads(local.read_text())
        if local.resolve().is_relative_to(Path(dest).resolve()):
            local.unlink()  # a download (never the store's own file): one table on disk at a time
        cols = table["columns"]
        for values in table["data"]:
            yield dict(zip(cols, values, strict=True))


def load_episode_outcomes(tracking_uri: str, records: Iterable[vocab.RunRecord]) -> EpisodeOutcomes:
    """Per-episode successes from each run's episode tables (``episodes/<epoch>.json``, or the
    ``episodes.json`` of older runs), the evidence that pairs two variants episode by episode.
    A run without them (imported, or not evaluated yet) is skipped; a table that exists but
    cannot be read is an error, never silently lost.
    """
    client = MlflowClient(tracking_uri)
    out: EpisodeOutcomes = {}
    with tempfile.TemporaryDirectory() as tmp:
        for rec in records:
            if rec.imported or not rec.evals or rec.mlflow_run_id is None:
                continue
            run_id = rec.mlflow_run_id
            for row in read_episode_rows(client, run_id, f"{tmp}/{run_id}", rec.artifact_uri):
                key = (run_id, str(row["task"]), int(row["epoch"]))
                episode = (int(row["eval_seed"]), int(row["seed"]))
                out.setdefault(key, {}).setdefault(episode, bool(row["success"]))
    return out
