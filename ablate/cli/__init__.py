"""The ``ablate`` command line. Thin wrappers only: parse arguments, call, map errors to exits.

Exit codes (one mapping, :mod:`ablate.cli.errors`): 0 success, 1 some run failed, 2 a user
mistake (bad spec, busy study), 130 Ctrl-C. Everything heavy (torch, Ray, MLflow, simulators) is
imported inside the command that needs it, so `ablate --help` imports none of it.
"""

from __future__ import annotations

import logging

import typer

from ablate.cli.diff import diff
from ablate.cli.eval_command import eval_command
from ablate.cli.gc_command import gc
from ablate.cli.plan_command import plan
from ablate.cli.records import export, import_records
from ablate.cli.report import import_results, report
from ablate.cli.run_command import run
from ablate.cli.schema_command import schema
from ablate.cli.slurm_command import slurm
from ablate.cli.status import status
from ablate.cli.tune_command import tune
from ablate.cli.ui_command import ui

# MLflow announces schema migrations at INFO on first use of a store; keep the output ours.
logging.getLogger("mlflow").setLevel(logging.WARNING)

app = typer.Typer(
    no_args_is_help=True,
    add_completion=False,
    help="Declarative, resumable ablation studies for point-cloud diffusion policies.",
)
app.command("plan")(plan)
app.command("run")(run)
app.command("tune")(tune)
app.command("ui")(ui)
app.command("slurm")(slurm)
app.command("report")(report)
app.command("import-results")(import_results)
app.command("export")(export)
app.command("import")(import_records)
app.command("gc")(gc)
app.command("status")(status)
app.command("eval")(eval_command)
app.command("diff")(diff)
app.command("schema")(schema)


if __name__ == "__main__":
    app()
