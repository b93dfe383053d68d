"""A study's name in place of its spec file: ``ablate run|plan|status|tune|diff STUDY``.

A STUDY|SPEC argument names a study when it could be a study name (no folder, no ``.yaml``),
a tracking store exists and some run carries that study tag; the spec is then the one the
study's latest invocation recorded on its parent run (``spec.yaml``), and the command says so in
its first line. A name that is both a file here and a study is refused, naming both.

Only :func:`names_study`'s store query needs MLflow, and only for a name-like argument with a
store: ``ablate plan specs/x.yaml`` imports none of it.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from ablate.redact import redact
from ablate.rules import ReportError
from ablate.spec.errors import NAME_PATTERN

if TYPE_CHECKING:
    from ablate.spec.models import StudySpec

SPEC_SUFFIXES = (".yaml", ".yml")  # an argument ending so is a spec file, never a study name


def _is_study(name: str, tracking_uri: str) -> bool:
    """Whether some run of the store carries this study tag (one query, not every run)."""
    from mlflow.tracking import MlflowClient

    from ablate import records as R
    from ablate.tracking.results import quote
    from ablate.tracking.store import all_experiment_ids

    client = MlflowClient(tracking_uri)
    ids = all_experiment_ids(client)
    found = ids and client.search_runs(ids, f"tags.`{R.TAG_STUDY}` = {quote(name)}", max_results=1)
    return bool(found)


def _name_like(arg: str) -> bool:
    """Whether an argument could be a study name (a path with a folder or a .yaml never is)."""
    return not arg.endswith(SPEC_SUFFIXES) and NAME_PATTERN.fullmatch(arg) is not None


def names_study(arg: str, tracking_uri: str | None) -> bool:
    """Whether a STUDY|SPEC argument names a study of the store (``tracking_uri``; None: there
    is no store yet) rather than a spec file. A name that is both a file here and a study is a
    ReportError naming both: which one was meant cannot be guessed (``./NAME`` is the file)."""
    if tracking_uri is None or not _name_like(arg) or not _is_study(arg, tracking_uri):
        return False
    if Path(arg).is_file():
        raise ReportError(
            f"{arg!r} is both a file ({Path(arg).resolve()}) and a study in the tracking "
            f"store {redact(tracking_uri)}: give the file as ./{arg}, or run from another "
            f"folder to mean the study"
        )
    return True


@dataclass(frozen=True)
class NamedSpec:
    """The spec a STUDY|SPEC argument stands for, and the line that says where it came from
    (None for a spec file: the user named it)."""

    spec: StudySpec
    note: str | None = None


def load_named_spec(
    arg: str,
    tracking_uri: str | None,
    overrides: Sequence[str] = (),
    allow_extends_outside: bool | None = None,
) -> NamedSpec:
    """A spec file's StudySpec, or the spec a study's latest invocation recorded on its parent
    run (``spec.yaml``, ``--set`` overrides applied to it); ``tracking_uri`` None: no store.
    Raises SpecError for a bad spec, ReportError for a name that is no file and no study."""
    from ablate.spec.loading import load_spec

    if names_study(arg, tracking_uri):
        assert tracking_uri is not None
        return recorded_spec(arg, tracking_uri, overrides)
    if _name_like(arg) and not Path(arg).exists():
        raise ReportError(_neither(arg, tracking_uri))
    return NamedSpec(load_spec(arg, overrides, allow_extends_outside=allow_extends_outside))


def _neither(arg: str, tracking_uri: str | None) -> str:
    if tracking_uri is None:  # said before MLflow is imported: at once
        return f"{arg!r} is no spec file, and there is no tracking store yet to hold a study"
    from ablate.tracking.results import list_studies

    studies = ", ".join(list_studies(tracking_uri)) or "none"
    return (
        f"{arg!r} is no spec file and no study in the tracking store {redact(tracking_uri)} "
        f"(studies: {studies})"
    )


def recorded_spec(study: str, tracking_uri: str, overrides: Sequence[str] = ()) -> NamedSpec:
    """The spec ``study``'s latest invocation recorded, with the note that says so."""
    from ablate.spec.loading import load_recorded_spec
    from ablate.tracking.results import load_recorded_spec_text, load_study_info

    info = load_study_info(tracking_uri, study)
    text = load_recorded_spec_text(tracking_uri, info.parent_run_id)
    if text is None:
        raise ReportError(
            f"study {study!r} has no recorded spec (only imported results, or runs from before "
            f"specs were recorded): give its spec file instead"
        )
    spec = load_recorded_spec(text, f"study {study}'s recorded spec.yaml", overrides)
    return NamedSpec(spec, recorded_note(study, tracking_uri, info.parent_run_id))


def recorded_note(study: str, tracking_uri: str, parent_run_id: str | None = None) -> str:
    """'study NAME: the spec recorded at its latest invocation (`ablate run ...`)': the first
    line of a command that was given a study's name instead of a spec file."""
    from mlflow.tracking import MlflowClient

    from ablate import records as R
    from ablate.tracking.results import load_study_info

    parent = parent_run_id or load_study_info(tracking_uri, study).parent_run_id
    client = MlflowClient(tracking_uri)
    if parent is None or R.ARTIFACT_SPEC not in {a.path for a in client.list_artifacts(parent)}:
        return f"study {study}: no spec recorded (imported results or an old store): every run"
    command = client.get_run(parent).data.tags.get(R.TAG_COMMAND)
    by = f" (`{redact(command)}`)" if command else ""
    return f"study {study}: the spec recorded at its latest invocation{by}"
