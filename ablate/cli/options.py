"""Command-line options shared by the commands of several modules (one definition each), and
the one way a command turns its STUDY|SPEC argument into a spec (:func:`load_study_spec`)."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import typer
from rich.markup import escape

from ablate.cli.errors import err

if TYPE_CHECKING:
    from ablate.spec.models import StudySpec
    from ablate.workdir import Workdir

TrackingUriOption = Annotated[
    str | None,
    typer.Option(
        "--tracking-uri",
        help="MLflow tracking store, e.g. http://host:5000 "
        "(default: $MLFLOW_TRACKING_URI, else the work directory's mlflow.db)",
        show_default=False,
    ),
]

WorkdirOption = Annotated[
    Path | None,
    typer.Option("--workdir", help="work directory with the MLflow store (default ./.ablate)"),
]

AllowExtendsOutsideOption = Annotated[
    bool,
    typer.Option(
        "--allow-extends-outside",
        help="let a spec's `extends:` read files outside its own folder tree and the shipped "
        "specs/ (refused by default: a spec from elsewhere must not make ablate read any file)",
    ),
]

SetOption = Annotated[
    list[str] | None,
    typer.Option(
        "--set",
        help="override a spec key after merging: key.path=value, list items as [N] "
        "(e.g. variants[1].diff.train.lr=1e-3; repeatable)",
    ),
]

SpecOrStudyArg = Annotated[
    str,
    typer.Argument(
        help="study spec (YAML), or the name of a study in the store: the spec its latest "
        "invocation recorded",
        show_default=False,
    ),
]


def load_study_spec(
    arg: str,
    workdir: Path | None,
    tracking_uri: str | None,
    overrides: Sequence[str] | None,
    allow_extends_outside: bool,
) -> StudySpec:
    """The spec a STUDY|SPEC argument stands for (ablate.tracking.studies.load_named_spec), read
    with the command's --workdir/--tracking-uri and writing nothing; a study's recorded spec is
    announced first, on stderr (stdout stays what --json promises)."""
    from ablate.tracking.studies import load_named_spec
    from ablate.workdir import Workdir

    wd = Workdir.resolve(workdir, tracking_uri, create=False)
    uri = wd.tracking_uri if wd.store_exists else None
    named = load_named_spec(arg, uri, overrides or (), allow_extends_outside)
    if named.note:
        err.print(escape(named.note), highlight=False)
    return named.spec


def announce_study(arg: str | None, workdir: Workdir) -> None:
    """For a command that resolves STUDY|SPEC itself (`ablate report`): the first line, on
    stderr, when ``arg`` names a study (a name that is also a file is refused here)."""
    from ablate.tracking.studies import names_study, recorded_note

    uri = workdir.tracking_uri if workdir.store_exists else None
    if arg and uri is not None and names_study(arg, uri):
        err.print(escape(recorded_note(arg, uri)), highlight=False)


WorkdirOpt = Annotated[
    Path | None, typer.Option("--workdir", help="work directory (default ./.ablate)")
]
JsonOpt = Annotated[bool, typer.Option("--json", help="print JSON instead of a table")]
AddressOpt = Annotated[
    str | None, typer.Option("--address", help="Ray cluster address (default: $RAY_ADDRESS)")
]
MaxParallelOpt = Annotated[
    int | None, typer.Option("--max-parallel", min=1, help="at most N runs at once")
]
ProgressOpt = Annotated[bool, typer.Option(help="live progress lines")]
StorageOpt = Annotated[
    str | None,
    typer.Option(
        "--storage",
        help="where workers keep checkpoints and journals: a path or s3://bucket/dir "
        "(default: $ABLATE_STORAGE, else the work directory)",
    ),
]
RetriesOpt = Annotated[
    int,
    typer.Option("--retries", min=0, max=100, help="relaunches of a failed run (each resumes)"),
]
