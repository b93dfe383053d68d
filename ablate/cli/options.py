"""Command-line options shared by the commands of several modules (one definition each)."""

from __future__ import annotations

from typing import Annotated

import typer

TrackingUriOption = Annotated[
    str | None,
    typer.Option(
        "--tracking-uri",
        help="MLflow tracking store, e.g. http://host:5000 "
        "(default: $MLFLOW_TRACKING_URI, else the work directory's mlflow.db)",
        show_default=False,
    ),
]

AllowExtendsOutsideOption = Annotated[
    bool,
    typer.Option(
        "--allow-extends-outside",
        help="let a spec's `extends:` read files outside its own folder tree and the shipped "
        "specs/ (refused by default: a spec from elsewhere must not make ablate read any file)",
    ),
]
