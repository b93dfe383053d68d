"""The one way the command line turns exceptions into messages and exit codes.

0 success, 1 some run failed (or the store cannot be read safely: nothing is lost, the
command stops), 2 a user mistake (bad spec, value, path, busy study), 130 Ctrl-C. A mistake is
one line on stderr, ``error: <message>``, never a traceback.

Each error class is named by its module, and checked only when that module has been imported:
an exception cannot come from a module that never ran, and the command line never imports
torch, Ray or MLflow just to be able to name their errors (`ablate --help` stays instant).

Messages and log lines are redacted (:func:`ablate.redact.redact`) on their way to the terminal:
whatever an error or a library's warning quotes (a tracking URI, a storage URI, a presigned
URL), its credentials are not printed.
"""

from __future__ import annotations

import logging
import sys
from collections.abc import Iterator
from contextlib import contextmanager

import typer
from rich.console import Console
from rich.markup import escape

from ablate.redact import redact

err = Console(stderr=True, soft_wrap=True)  # one greppable line per problem


class RedactingFilter(logging.Filter):
    """Redacts a log record's message (ablate's warnings, MLflow's, Ray's) before it prints."""

    def filter(self, record: logging.LogRecord) -> bool:
        message = record.getMessage()
        cleaned = redact(message)
        if cleaned != message:
            record.msg, record.args = cleaned, None
        return True


# The command line configures no logging handler: records reach stderr through Python's
# last-resort handler, which therefore redacts them.
_last = logging.lastResort
if _last is not None and not any(isinstance(f, RedactingFilter) for f in _last.filters):
    _last.addFilter(RedactingFilter())

USER_ERRORS = (  # exit 2
    ("ablate.spec.errors", "SpecError"),
    ("ablate.workdir", "WorkdirError"),
    ("ablate.storage", "StorageError"),
    ("ablate.execution.scheduler", "StudyBusyError"),
    ("ablate.execution.ray_init", "RayUnavailableError"),
    ("ablate.execution.slurm", "SlurmError"),
    ("ablate.rules", "ReportError"),
    ("ablate.rules", "CheckpointRuleError"),
    ("ablate.rules", "UnknownStudyError"),
    ("ablate.tracking.reference", "ReferenceImportError"),
    ("ablate.tracking_server", "TrackingServerError"),
    ("ablate.tune", "TuneError"),
    ("ablate.tracking.bundle.schema", "BundleError"),
)
STORE_ERRORS = (("ablate.tracking.run_log", "TrackingError"),)  # exit 1


def _matches(error: BaseException, names: tuple[tuple[str, str], ...]) -> bool:
    for module, name in names:
        loaded = sys.modules.get(module)
        if loaded is not None and isinstance(error, getattr(loaded, name)):
            return True
    return False


def fail(message: str, code: int = 2) -> typer.Exit:
    err.print(f"[red]error:[/red] {escape(redact(message))}", highlight=False)
    return typer.Exit(code)


@contextmanager
def user_errors(resume_hint: str | None = None) -> Iterator[None]:
    """Map what a command raises to its message and exit code (see the module docstring)."""
    try:
        yield
    except KeyboardInterrupt:
        err.print(f"interrupted; {resume_hint}" if resume_hint else "interrupted")
        raise typer.Exit(130) from None
    except Exception as e:
        if _matches(e, USER_ERRORS):
            raise fail(str(e)) from None
        if _matches(e, STORE_ERRORS):
            raise fail(str(e), code=1) from None
        damage = _store_damage(e)
        if damage is not None:
            raise fail(damage) from None
        raise


DAMAGE_WORDS = ("database disk image is malformed", "file is not a database")


def _store_damage(error: BaseException) -> str | None:
    """A damaged sqlite store found mid-query (past the header check of ablate.workdir): one
    line naming the file, instead of the hundreds of lines SQLAlchemy and MLflow raise."""
    seen: BaseException | None = error
    for _ in range(20):
        if seen is None:
            return None
        text = str(seen)
        word = next((w for w in DAMAGE_WORDS if w in text), None)
        if word is not None:
            from ablate import workdir

            return workdir.damaged_store_message(workdir.ACTIVE_STORE, word)
        seen = seen.__cause__ or seen.__context__
    return None
