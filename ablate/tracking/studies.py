"""Which study a command means: a study name, a spec path, or the store's only study.

A spec path also says how to present the study (rule, baseline, method, variant order) and
what it planned (the validated spec); those hints travel with the name, so every command that
takes a STUDY|SPEC argument reads them one way.
"""

from __future__ import annotations

import dataclasses
import logging
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from ablate.rules import ReportError
from ablate.tracking.named import SPEC_SUFFIXES, names_study
from ablate.tracking.results import StudyInfo, list_studies

if TYPE_CHECKING:
    from ablate.spec.models import StudySpec
    from ablate.tracking.reader import StudyReader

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
    from ablate.records import spec_digest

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
    studies = list_studies(uri) if uri is not None else source.list_studies()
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
