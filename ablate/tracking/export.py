"""`ablate export STUDY|SPEC`: a study's finished runs as run records (ablate.tracking.bundle).

The runs are exactly those a report of the same argument stands on (ablate.tracking.scope: the
spec's planned run keys, else the plan the study recorded), finished ones only, with the study's
imported reference columns; the bundle keeps that plan, the spec as recorded and the study's
presentation (checkpoint rule, baseline, method, variant order). Its default place is
``reports/<study>/records``, where a published report keeps its evidence.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

from ablate.rules import ReportError
from ablate.spec.errors import check_name
from ablate.tracking.bundle.write import Written, write_bundle
from ablate.tracking.reader import RecordedPlan, StudyReader
from ablate.tracking.scope import Scope, resolve_scope
from ablate.tracking.studies import SpecHints, presented, resolve_study

RECORDS_DIR = "records"


def default_report_dir(study: str) -> Path:
    """Where `ablate report` writes a study's report: ``reports/<study>``."""
    return Path("reports") / re.sub(r"[^\w.-]+", "_", study)


def plan_of(scope: Scope) -> RecordedPlan | None:
    """The plan a bundle keeps: the scope's planned runs, described as its caption says."""
    if scope.planned is None:
        return None
    return RecordedPlan(list(scope.planned), list(scope.tasks), scope.description)


def spec_text_of(reader: StudyReader, scope: Scope, hints: SpecHints | None, info) -> str | None:
    """The spec the plan comes from, as YAML: a given spec file's, else the recorded one."""
    if hints is not None and hints.spec is not None:
        from ablate.spec.loading import dump_spec

        return dump_spec(hints.spec)
    return reader.recorded_spec_text(info)


@dataclass(frozen=True)
class Exported:
    study: str
    written: Written
    unfinished: int  # planned runs left out because they have not finished


def export_study(
    reader: StudyReader,
    study_or_spec: str | None,
    out: Path | None = None,
    *,
    all_configs: bool = False,
    checkpoints: bool = False,
) -> Exported:
    """Write the study's finished runs (see the module docstring) as records into ``out``."""
    study, hints = resolve_study(study_or_spec, reader)
    try:
        check_name(study, "study")  # it names the default folder: no "..", no "/"
    except ValueError as e:
        raise ReportError(f"{e} (got {study!r})") from None
    info = reader.study_info(study)
    scope = resolve_scope(reader, study, info, hints, all_configs)
    kept = [scope.original(r) for r in scope.apply(reader.runs(study))]
    finished = [r for r in kept if r.imported or r.status == "FINISHED"]
    if not any(not r.imported for r in finished):
        raise ReportError(f"study {study!r} has no finished runs of this configuration to export")
    target = out or default_report_dir(study) / RECORDS_DIR
    written = write_bundle(
        reader,
        presented(info, hints),
        finished,
        target,
        plan=plan_of(scope),
        spec_text=spec_text_of(reader, scope, hints, info),
        checkpoints=checkpoints,
    )
    unfinished = sum(1 for r in kept if not r.imported and r.status != "FINISHED")
    unfinished += len(scope.absent)
    return Exported(study, written, unfinished)


__all__ = ["RECORDS_DIR", "Exported", "default_report_dir", "export_study", "plan_of"]
