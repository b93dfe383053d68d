"""Where a study's state lives: one work directory holds the MLflow store, artifacts and caches.

With a tracking URI (an MLflow tracking server, or any other MLflow store) the runs, metrics and
artifacts live there instead; the work directory keeps what only the driver's machine needs:
the per-run checkpoints and journals while runs train, the demo caches, and the local half of
each study's lock.

A study's lock has two halves. The file lock here (``locks/<study>.lock``) refuses a second
driver in the same work directory at once, without touching the store. The store's lease
(:mod:`ablate.tracking.study_lease`) refuses a driver on another machine or in another work
directory against the same tracking store: the runs live there, so the lock must too.
"""

from __future__ import annotations

import fcntl
import os
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

from filelock import FileLock, Timeout

from ablate.storage import check_storage, join

DEFAULT_WORKDIR = Path(".ablate")


class WorkdirError(ValueError):
    """A --workdir (or $ABLATE_WORKDIR) that cannot be used; a user mistake (exit code 2)."""


class StudyBusyError(RuntimeError):
    """Another driver holds this study (in this work directory, or in the tracking store)."""


@dataclass(frozen=True)
class Workdir:
    """Layout of a work directory (default ``./.ablate``, or ``$ABLATE_WORKDIR``).

    mlflow.db    sqlite tracking store (unless a tracking URI is given)
    artifacts/   MLflow artifact root (a tracking URI's server chooses its own)
    data/        benchmark demo caches (zarr; each Ray node keeps its own at this path)
    runs/<key>/  run state: checkpoint + event journal while a run trains (unless --storage)
    optuna.db    Optuna storage for `ablate tune`

    ``--storage``/``$ABLATE_STORAGE`` moves ``runs/`` elsewhere, e.g. ``s3://bucket/dir`` when
    the cluster's nodes share no filesystem with the driver (:mod:`ablate.storage`).
    """

    root: Path
    tracking_uri_override: str | None = None
    storage_override: str | None = None

    @classmethod
    def resolve(
        cls,
        path: str | Path | None = None,
        tracking_uri: str | None = None,
        create: bool = True,
        storage: str | None = None,
    ) -> Workdir:
        """The work directory; created unless ``create`` is False (read-only commands).

        The tracking store is ``tracking_uri`` (``--tracking-uri``), else $MLFLOW_TRACKING_URI,
        else the work directory's sqlite file. A tracking server (``http(s)://``) must answer
        now: a study must not start, nor a report read, against a server that is not there.
        Run state lives in ``storage`` (``--storage``, else $ABLATE_STORAGE, else this folder).
        """
        chosen = path or os.environ.get("ABLATE_WORKDIR") or DEFAULT_WORKDIR
        root = Path(chosen).expanduser().resolve()
        if root.exists() and not root.is_dir():
            raise WorkdirError(f"work directory {root} exists and is not a directory")
        uri = tracking_uri or os.environ.get("MLFLOW_TRACKING_URI") or None
        if uri is not None:
            from ablate.tracking_server import check_reachable, is_server_uri

            if is_server_uri(uri):
                check_reachable(uri)  # seconds and one line, not MLflow's minutes of retries
        if create:
            try:
                root.mkdir(parents=True, exist_ok=True)
            except OSError as e:
                raise WorkdirError(f"cannot create work directory {root}: {e.strerror}") from None
        chosen_storage = storage or os.environ.get("ABLATE_STORAGE") or None
        checked = None if chosen_storage is None else check_storage(chosen_storage)
        return cls(root, uri, checked)

    @property
    def store_exists(self) -> bool:
        """False for a fresh work directory: read-only commands then need not create a store
        (nor import MLflow). A damaged ``mlflow.db`` is a WorkdirError naming it; an empty
        (0-byte) one is no store, said once on stderr, and never written by a reader."""
        if self.tracking_uri_override is not None:
            return True
        path = self.root / "mlflow.db"
        if not path.exists():
            return False
        global ACTIVE_STORE
        ACTIVE_STORE = path
        problem = sqlite_store_problem(path)
        if problem == EMPTY:
            _warn_once(
                f"warning: {path} is an empty file (0 bytes), not a tracking store: read as no "
                f"store, and nothing is written to it here; `ablate run` replaces it with a new "
                f"store, `ablate import DIR` loads a study's run records into one"
            )
            return False
        if problem is not None:
            raise WorkdirError(damaged_store_message(path, problem))
        return True

    @property
    def tracking_uri(self) -> str:
        return self.tracking_uri_override or f"sqlite:///{self.root / 'mlflow.db'}"

    @property
    def artifact_root(self) -> Path:
        return self.root / "artifacts"

    @property
    def data_dir(self) -> Path:
        return self.root / "data"

    def run_dir(self, run_key: str) -> Path:
        """The run's state directory in the work directory (the default storage)."""
        return self.root / "runs" / run_key

    @property
    def storage(self) -> str:
        """Where run state lives: a local path (default: this directory) or a URI."""
        return self.storage_override or str(self.root)

    def run_location(self, run_key: str) -> str:
        """The run's state in storage, as workers are told it (a path or a URI)."""
        return join(self.storage, "runs", run_key)

    @property
    def optuna_storage(self) -> str:
        return f"sqlite:///{self.root / 'optuna.db'}"

    @property
    def existing_optuna_storage(self) -> str | None:
        """The Optuna storage if `ablate tune` ever ran here (readers must not create it)."""
        return self.optuna_storage if (self.root / "optuna.db").exists() else None


EMPTY = "empty (0 bytes)"
SQLITE_MAGIC = b"SQLite format 3\x00"
# The sqlite file the command in this process reads (set by Workdir.store_exists), so that a
# damage only found mid-query (ablate.cli.errors) can still name the file.
ACTIVE_STORE: Path | None = None
_warned: set[str] = set()


def _warn_once(message: str) -> None:
    import logging

    if message not in _warned:
        _warned.add(message)
        logging.getLogger(__name__).warning(message)


def sqlite_store_problem(path: Path) -> str | None:
    """What is wrong with the sqlite file at ``path`` as a whole database, else None.

    From its header alone (no query, no lock): the SQLite magic string, and the database size
    the header records against the file's size, so a truncated copy is found before MLflow
    trips over it with hundreds of lines of traceback. ``EMPTY`` for a 0-byte file.
    """
    try:
        size = path.stat().st_size
        with path.open("rb") as f:
            header = f.read(100)
    except OSError as e:
        return f"cannot be read ({e.strerror})"
    if size == 0:
        return EMPTY
    if len(header) < 100 or not header.startswith(SQLITE_MAGIC):
        return "not an SQLite database (its header is damaged)"
    page_size = int.from_bytes(header[16:18], "big")
    page_size = 65536 if page_size == 1 else page_size
    pages = int.from_bytes(header[28:32], "big")
    valid = header[92:96] == header[24:28]  # the recorded size is current (SQLite >= 3.7.0)
    if valid and pages and size < page_size * pages:
        return f"truncated ({size} bytes; its header records {page_size * pages})"
    return None


def damaged_store_message(path: Path | None, problem: str) -> str:
    """The one line a damaged store gets, whoever finds it."""
    where = str(path) if path is not None else "the tracking store"
    return (
        f"{where}: the tracking store is damaged: {problem}. Restore it from a backup, or move "
        f"it aside and `ablate import` the study's run records (reports/<study>/records) into "
        f"a new one; `ablate run` then trains only what the records lack"
    )


def _lock_path(workdir: Workdir, study: str) -> Path:
    return workdir.root / "locks" / f"{study}.lock"


@contextmanager
def study_lock(workdir: Workdir, study: str) -> Iterator[None]:
    """Exclusive right to drive ``study`` from this work directory; the lock file names the
    holder's pid (informational). The store's lease is taken by the tracker, beside it."""
    path = _lock_path(workdir, study)
    path.parent.mkdir(parents=True, exist_ok=True)
    lock = FileLock(path, timeout=0)
    try:
        lock.acquire()
    except Timeout:
        raise StudyBusyError(
            f"study {study!r} is being run by another ablate process in {workdir.root}"
        ) from None
    try:
        with path.open("w") as f:
            f.write(str(os.getpid()))
        yield
    finally:
        lock.release()


def study_locked(workdir: Workdir, study: str) -> bool:
    """True while some driver in this work directory runs ``study``.

    Read-only: probes the lock with a shared, non-blocking flock on a read-only handle, so
    ``ablate status`` never creates or rewrites the lock file of a running study.
    """
    try:
        f = _lock_path(workdir, study).open("rb")
    except FileNotFoundError:
        return False
    with f:
        try:
            fcntl.flock(f, fcntl.LOCK_SH | fcntl.LOCK_NB)
        except BlockingIOError:
            return True
        fcntl.flock(f, fcntl.LOCK_UN)
        return False
