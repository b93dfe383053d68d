"""The one interface every consumer of a study's results reads through.

Two implementations: :class:`ablate.tracking.mlflow_reader.MlflowReader` (an MLflow tracking store:
the work directory's sqlite file or a server) and :class:`ablate.tracking.bundle.read.
BundleReader` (run records: the Parquet files `ablate export` and `ablate report` write). The
report, the records writer and `ablate import` see only this interface, so a report recomputed
from committed records goes through exactly the code that made it from the store, and only
``tracking/`` talks to MLflow.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol

from ablate import vocab
from ablate.spec.errors import flatten_keys

if TYPE_CHECKING:
    from ablate.tracking.extra_evals import ExtraEval
    from ablate.tracking.results import EpisodeOutcomes, StudyInfo

# Config keys that name a run's slot (seed, tasks), not its configuration: two runs of one
# variant that differ only there are the same configuration on another seed or task.
SLOT_CONFIG_KEYS = frozenset({"seed", "train.seed", "tasks", "dataset_digest"})


@dataclass(frozen=True)
class MetricPoint:
    key: str
    step: int
    value: float
    timestamp: int


def attempt_seconds(history: list[MetricPoint], run_s: float | None = None) -> list[float]:
    """A run's seconds per attempt, in attempt order (one METRIC_ATTEMPT_SECONDS point each).
    Runs older than those points logged none: given ``run_s``, that was their one attempt's."""
    points = sorted((p.step, p.value) for p in history if p.key == vocab.METRIC_ATTEMPT_SECONDS)
    return [v for _, v in points] or ([float(run_s)] if run_s is not None else [])


@dataclass(frozen=True)
class RecordedPlan:
    """The plan a bundle was exported under: the runs it planned, at that code version."""

    planned: list[vocab.PlannedRun]
    tasks: list[str]
    description: str  # for captions: where the plan comes from


@dataclass
class Source:
    """What a report was read from, as provenance states it."""

    kind: str  # "mlflow" | "records"
    location: str  # the tracking URI (redacted by provenance) or the records folder
    details: dict[str, Any] = field(default_factory=dict)  # records: the manifest's digest, ...


class StudyReader(Protocol):
    """Read-only access to studies and their runs (the report's only way in)."""

    def source(self) -> Source: ...

    def list_studies(self) -> list[str]: ...

    def study_info(self, study: str) -> StudyInfo:
        """The study's presentation tags; raises UnknownStudyError listing those that exist."""
        ...

    def recorded_spec_text(self, info: StudyInfo) -> str | None: ...

    def recorded_plan(self, info: StudyInfo) -> RecordedPlan | None:
        """The plan the runs were recorded under, when the source keeps one (records do);
        None: plan the recorded spec with this code."""
        ...

    def runs(self, study: str) -> list[vocab.RunRecord]:
        """Every trained and imported run of the study (all attempts), oldest first."""
        ...

    def episode_outcomes(self, records: Iterable[vocab.RunRecord]) -> EpisodeOutcomes: ...

    def episode_rows(self, record: vocab.RunRecord) -> Iterator[dict[str, Any]]: ...

    def metric_history(self, record: vocab.RunRecord) -> list[MetricPoint]: ...

    def study_wall(self, info: StudyInfo) -> list[float]:
        """Wall seconds of each `ablate run` invocation of the study, oldest first."""
        ...

    def config(self, record: vocab.RunRecord) -> dict[str, Any] | None:
        """The run's resolved identity (what its run key hashes), None if not recorded."""
        ...

    def rollouts(self, record: vocab.RunRecord) -> list[str]:
        """Artifact paths of the run's recorded rollouts (``rollouts/<task>/...``)."""
        ...

    def extra_evals(self, study: str) -> list[ExtraEval]: ...

    def checkpoint(self, record: vocab.RunRecord, dest: Path) -> Path | None:
        """The run's final checkpoint copied under ``dest``; None when there is none."""
        ...

    def attach_report(self, info: StudyInfo, paths: Sequence[Path]) -> str | None:
        """Keep the report's files with the study (MLflow: artifacts of its parent run); the
        id it was attached to, or None where the source keeps none (records are read-only)."""
        ...


def flatten(config: dict[str, Any]) -> dict[str, str]:
    """Nested config -> {"policy.unet.down_dims": "[64, 128]", ...}: a run's MLflow params
    (text), and the form in which readers compare configurations."""
    return {
        k: json.dumps(v) if isinstance(v, list | tuple) else str(v)
        for k, v in flatten_keys(config).items()
    }


def config_key(record: vocab.RunRecord) -> str | None:
    """A digest of the run's configuration without its slot (seed, tasks): equal for the runs
    of one configuration of a variant, different for an edited spec's. None when the run
    recorded no configuration (published numbers)."""
    if not record.config:
        return None
    items = sorted((k, v) for k, v in record.config.items() if k not in SLOT_CONFIG_KEYS)
    return hashlib.sha256(repr(items).encode()).hexdigest()


def config_difference(a: dict[str, str], b: dict[str, str]) -> list[str]:
    """``key: a -> b`` for every configuration key (outside the slot) where two runs differ."""
    keys = sorted((set(a) | set(b)) - SLOT_CONFIG_KEYS)
    return [f"{k}: {a.get(k, '-')} -> {b.get(k, '-')}" for k in keys if a.get(k) != b.get(k)]
