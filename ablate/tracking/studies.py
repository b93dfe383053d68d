"""Which study a command means: a study name, a spec path, or the store's only study.

A STUDY|SPEC argument names a study when it could be a study name (no folder, no ``.yaml``),
a tracking store exists and some run carries that study tag; the spec is then the one the
study's latest invocation recorded on its parent run (``spec.yaml``), and the command says so in
its first line. A name that is both a file here and a study is refused, naming both. A spec
path also says how to present the study (rule, baseline, method, variant order) and what it
planned (the validated spec); those hints travel with the name, so every command that takes a
STUDY|SPEC argument reads them one way.

Only the store's queries need MLflow, imported where they run: ``ablate plan specs/x.yaml``
imports none of it.
"""

from __future__ import annotations

import dataclasses
import logging
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from ablate.redact import redact
from ablate.rules import ReportError, UnknownStudyError
from ablate.spec.errors import NAME_PATTERN

if TYPE_CHECKING:
    from ablate.spec.models import StudySpec
    from ablate.tracking.reader import StudyReader
    from ablate.tracking.results import StudyInfo

SPEC_SUFFIXES = (".yaml", ".yml")  # an argument ending so is a spec file, never a study name


def _is_study(name: str, tracking_uri: str) -> bool:
    """Whether some run of the store carries this study tag (one query, not every run)."""
    from ablate.tracking.sqlite_peek import study_names

    if (names := study_names(tracking_uri)) is not None:  # the local store: no MLflow
        return name in names
    from mlflow.tracking import MlflowClient

    from ablate import vocab
    from ablate.tracking.results import quote
    from ablate.tracking.store import all_experiment_ids

    client = MlflowClient(tracking_uri)
    ids = all_experiment_ids(client)
    found = ids and client.search_runs(
        ids, f"tags.`{vocab.TAG_STUDY}` = {quote(name)}", max_results=1
    )
    return bool(found)


def known_studies(tracking_uri: str) -> list[str]:
    """The studies of the store: from the sqlite file directly when it is one, else MLflow."""
    from ablate.tracking.sqlite_peek import study_names

    names = study_names(tracking_uri)
    if names is None:
        from ablate.tracking.results import list_studies

        names = list_studies(tracking_uri)
    return names


def check_study_named(arg: str | None, tracking_uri: str) -> None:
    """UnknownStudyError at once for an argument that can only be a study's name (no file of
    that name here, no spec suffix) and names none of the store's studies."""
    if arg and _name_like(arg) and not Path(arg).exists():
        names = known_studies(tracking_uri)
        if arg not in names:
            raise UnknownStudyError(arg, names)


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
    studies = ", ".join(known_studies(tracking_uri)) or "none"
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

    from ablate import vocab
    from ablate.tracking.results import load_study_info

    parent = parent_run_id or load_study_info(tracking_uri, study).parent_run_id
    client = MlflowClient(tracking_uri)
    if parent is None or vocab.ARTIFACT_SPEC not in {a.path for a in client.list_artifacts(parent)}:
        return f"study {study}: no spec recorded (imported results or an old store): every run"
    command = client.get_run(parent).data.tags.get(vocab.TAG_COMMAND)
    by = f" (`{redact(command)}`)" if command else ""
    return f"study {study}: the spec recorded at its latest invocation{by}"


log = logging.getLogger(__name__)


@dataclass(frozen=True)
class SpecHints:
    """What a spec file says about presentation, when the tracker has not recorded it."""

    name: str
    checkpoint: str | None = None
    baseline: str | None = None
    method: str | None = None
    variants: tuple[str, ...] = ()
    path: str | None = None
    digest: str | None = None  # of the validated spec, as `ablate run` tags the study with it
    spec: StudySpec | None = None  # the validated spec: the report plans its run keys


def read_spec_hints(path: Path) -> SpecHints:
    """The study name (from ``name:``) and, if ablate.spec can load it, rule and variant order.
    The file is read within the spec bounds (ablate.spec.errors): a hostile file is one line."""
    from ablate.spec.loading import load_spec
    from ablate.spec.models import SpecError
    from ablate.spec.reading import MAX_SPEC_BYTES, load_yaml_text

    try:
        if path.is_file() and path.stat().st_size > MAX_SPEC_BYTES:
            raise ReportError(f"{path}: cannot read spec: larger than {MAX_SPEC_BYTES} bytes")
        raw = load_yaml_text(path.read_text(), str(path)) or {}
    except (OSError, UnicodeDecodeError) as e:
        raise ReportError(f"{path}: cannot read spec: {e}") from None
    except SpecError as e:
        raise ReportError(f"{path}: cannot read spec: {e.issues[0].message}") from None
    name = raw.get("name") if isinstance(raw, dict) else None

    try:
        spec = load_spec(path)
    except SpecError as e:
        if not name:
            raise ReportError(f"{path}: spec has no 'name:' field") from None
        # The study's runs still carry their settings; say that the spec's are not used.
        problems = "; ".join(str(i) for i in e.issues[:3])
        log.warning(
            "warning: %s does not load (%s); reporting study %r with the checkpoint rule and "
            "variant order recorded in the tracking store instead",
            path,
            problems,
            name,
        )
        return SpecHints(str(name), path=str(path))
    from ablate.vocab import spec_digest

    return SpecHints(
        name or spec.name,
        spec.eval.checkpoint,
        spec.baseline,
        spec.method,
        tuple(v.name for v in spec.variants),
        str(path),
        spec_digest(spec),
        spec,
    )


def resolve_study(
    study_or_spec: str | None, source: str | StudyReader
) -> tuple[str, SpecHints | None]:
    """A study name, a spec path, or nothing (only valid when ``source``, a tracking URI or a
    reader, holds one study). A name that is both a file and a study of a tracking store is
    refused (:func:`names_study`)."""
    uri = source if isinstance(source, str) else None

    def is_study(name: str) -> bool:
        return names_study(name, uri) if uri is not None else name in source.list_studies()

    if study_or_spec and (
        study_or_spec.endswith(SPEC_SUFFIXES)
        or (Path(study_or_spec).is_file() and not is_study(study_or_spec))
    ):
        hints = read_spec_hints(Path(study_or_spec))
        return hints.name, hints
    if study_or_spec:
        return study_or_spec, None
    if uri is not None:
        from ablate.tracking.results import list_studies

        studies = list_studies(uri)
    else:
        studies = source.list_studies()
    if len(studies) == 1:
        return studies[0], None
    found = ", ".join(studies) if studies else "none"
    where = "this tracking store" if uri is not None else "these records"
    raise ReportError(f"name a study or spec; studies in {where}: {found}")


def presented(info: StudyInfo, hints: SpecHints | None, **chosen: str | None) -> StudyInfo:
    """The study as a report presents it: a spec file's rule, baseline, method and variant
    order over the store's tags, and explicit choices (``checkpoint_rule=``, ``baseline=``,
    ``method=``) over both. Records carry this, so a report made from them presents the same."""
    pick = lambda key, hint, tag: chosen.get(key) or hint or tag  # noqa: E731
    return dataclasses.replace(
        info,
        checkpoint_rule=pick("checkpoint_rule", hints and hints.checkpoint, info.checkpoint_rule),
        baseline=pick("baseline", hints and hints.baseline, info.baseline),
        method=pick("method", hints and hints.method, info.method),
        variant_order=list((hints.variants if hints else ()) or info.variant_order),
    )
