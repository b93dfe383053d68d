"""The MLflow implementation of :class:`ablate.tracking.reader.StudyReader`.

A thin adapter over the store readers of :mod:`ablate.tracking.results` (runs, evaluations,
episode tables), :mod:`ablate.tracking.rollouts` and :mod:`ablate.tracking.extra_evals`.
"""

from __future__ import annotations

import tempfile
from collections.abc import Iterable, Iterator, Sequence
from pathlib import Path
from typing import Any

from mlflow.tracking import MlflowClient

from ablate import vocab
from ablate.tracking.extra_evals import ExtraEval, load_extra_evals
from ablate.tracking.reader import MetricPoint, Source
from ablate.tracking.results import (
    EpisodeOutcomes,
    RunArtifacts,
    StudyInfo,
    list_studies,
    load_episode_outcomes,
    load_recorded_spec_text,
    load_study_info,
    load_study_runs,
    read_episode_rows,
)
from ablate.tracking.rollouts import rollout_artifacts


class MlflowReader:
    """:class:`ablate.tracking.reader.StudyReader` over an MLflow tracking store."""

    def __init__(self, tracking_uri: str) -> None:
        self.tracking_uri = tracking_uri
        self.client = MlflowClient(tracking_uri)
        # run id -> its metric points: a report reads each run's history for the mechanism
        # table, its figure, the busy time and the records; one request per key, once
        self._histories: dict[str, list[MetricPoint]] = {}

    def source(self) -> Source:
        return Source("mlflow", self.tracking_uri)

    def list_studies(self) -> list[str]:
        return list_studies(self.tracking_uri)

    def study_info(self, study: str) -> StudyInfo:
        return load_study_info(self.tracking_uri, study)

    def recorded_spec_text(self, info: StudyInfo) -> str | None:
        return load_recorded_spec_text(self.tracking_uri, info.parent_run_id)

    def recorded_plan(self, info: StudyInfo) -> None:
        return None  # the store keeps the spec; the plan is made from it by this code

    def runs(self, study: str) -> list[vocab.RunRecord]:
        return load_study_runs(self.tracking_uri, study, all_attempts=True)

    def episode_outcomes(self, records: Iterable[vocab.RunRecord]) -> EpisodeOutcomes:
        return load_episode_outcomes(self.tracking_uri, records)

    def episode_rows(self, record: vocab.RunRecord) -> Iterator[dict[str, Any]]:
        if record.mlflow_run_id is None:
            return
        with tempfile.TemporaryDirectory() as tmp:
            yield from read_episode_rows(
                self.client, record.mlflow_run_id, tmp, record.artifact_uri
            )

    def metric_history(self, record: vocab.RunRecord) -> list[MetricPoint]:
        run_id = record.mlflow_run_id
        if run_id is None:
            return []
        if run_id not in self._histories:
            self._histories[run_id] = [
                MetricPoint(m.key, int(m.step), float(m.value), int(m.timestamp))
                for key in sorted(record.metrics)
                for m in self.client.get_metric_history(run_id, key)
            ]
        return list(self._histories[run_id])

    def study_wall(self, info: StudyInfo) -> list[float]:
        if info.parent_run_id is None:
            return []
        history = self.client.get_metric_history(info.parent_run_id, vocab.METRIC_STUDY_WALL)
        return [m.value for m in sorted(history, key=lambda m: (m.timestamp, m.step))]

    def config(self, record: vocab.RunRecord) -> dict[str, Any] | None:
        import yaml

        if record.mlflow_run_id is None:
            return None
        repo = RunArtifacts(self.client, record.mlflow_run_id, record.artifact_uri)
        if vocab.ARTIFACT_CONFIG not in {a.path for a in repo.repo.list_artifacts()}:
            return None
        with tempfile.TemporaryDirectory() as tmp:
            text = repo.download(vocab.ARTIFACT_CONFIG, tmp).read_text(encoding="utf-8")
        config = yaml.safe_load(text)
        config.pop("name", None)  # the run's name is logged beside its identity, not in it
        return config

    def rollouts(self, record: vocab.RunRecord) -> list[str]:
        if record.mlflow_run_id is None:
            return []
        return rollout_artifacts(self.client, record.mlflow_run_id)

    def extra_evals(self, study: str) -> list[ExtraEval]:
        return load_extra_evals(self.tracking_uri, study)

    def checkpoint(self, record: vocab.RunRecord, dest: Path) -> Path | None:
        if record.mlflow_run_id is None:
            return None
        repo = RunArtifacts(self.client, record.mlflow_run_id, record.artifact_uri)
        folder = {a.path: a for a in repo.repo.list_artifacts()}.get(vocab.ARTIFACT_CHECKPOINT_DIR)
        if folder is None or not folder.is_dir:
            return None
        files = [a.path for a in repo.repo.list_artifacts(vocab.ARTIFACT_CHECKPOINT_DIR)]
        return repo.download(files[0], dest) if files else None

    def attach_report(self, info: StudyInfo, paths: Sequence[Path]) -> str | None:
        if info.parent_run_id is None:
            return None
        for path in paths:
            self.client.log_artifact(info.parent_run_id, str(path), artifact_path="report")
        return info.parent_run_id
