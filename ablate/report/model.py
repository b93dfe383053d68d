"""The report as data: what `ablate report` computed, before any file is written.

Its own module so that the writers of its parts (captions, provenance) and the builder can
all name it without importing each other.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import pandas as pd

from ablate import vocab
from ablate.report.preflight import FORMATS
from ablate.report.summary import ColumnInfo, Summary
from ablate.report.tables import PerTaskTable
from ablate.report.uncertainty import Posterior
from ablate.rules import DEFAULT_SEED_SD, CheckpointRule
from ablate.tracking.results import StudyInfo
from ablate.tracking.scope import Scope


@dataclass
class StudyReport:
    study: str
    info: StudyInfo
    rule: CheckpointRule
    tidy: pd.DataFrame
    selected: pd.DataFrame
    columns: dict[str, ColumnInfo]
    categories: dict[str, str]
    per_task: PerTaskTable
    summary: Summary
    posterior: Posterior
    missing: list[str] = field(default_factory=list)
    scope: Scope | None = None  # the plan the runs were restricted to (ablate.tracking.scope)
    records: list[vocab.RunRecord] = field(default_factory=list)  # the runs the report stands on
    # published runs of other benchmarks (report/paper.py), also in ``records``
    beside: list[vocab.RunRecord] = field(default_factory=list)


@dataclass
class ReportOptions:
    formats: tuple[str, ...] = FORMATS
    figure: bool = False
    digits: int = 1
    checkpoint: str | None = None  # overrides the study's rule
    baseline: str | None = None  # overrides the parent run's tag
    method: str | None = None
    reps: int = 2000
    seed_sd: float = DEFAULT_SEED_SD  # prior seed-to-seed SD (fraction) when one seed per cell
    resample_tasks: bool = False  # also resample tasks within categories (claims about tasks)
    independent_seeds: bool = False  # treat the variants of a seed as sharing nothing
    optuna_storage: str | None = None  # with figure: add the tuning figures of a tuned study
    all_configs: bool = False  # every configuration of the study, not only the spec's run keys
    include_extra_evals: bool = False  # also list `ablate eval` results (extra_evals.md)


@dataclass(frozen=True)
class Evidence:
    """The records written beside a report (provenance names them)."""

    path: Path
    manifest_sha256: str
    runs: int
    bytes: int
