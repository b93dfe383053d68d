"""The report as data: what `ablate report` computed, before any file is written.

Its own module so that the writers of its parts (captions, provenance) and the builder can
all name it without importing each other.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import pandas as pd

from ablate.report.scope import Scope
from ablate.report.summary import ColumnInfo, Summary
from ablate.report.tables import PerTaskTable
from ablate.report.uncertainty import Posterior
from ablate.tracking.results import StudyInfo
from ablate.types import CheckpointRule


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
    scope: Scope | None = None  # the plan the runs were restricted to (ablate.report.scope)
