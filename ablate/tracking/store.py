"""The few MLflow store operations every part of ablate shares (one implementation each).

- ``search_runs`` / ``search_all_runs``: every page of a run search (in given experiments, or
  in all of them), oldest first;
- ``get_or_create_experiment``: a study's experiment, created tagged as a model-training
  experiment, so MLflow 3's UI opens it on its runs (not on the GenAI tracing page); read-only
  for readers (``create=False``);
- ``comparison_url``, ``experiment_url``, ``home_url``: UI pages (in the model-training view);
- ``create_sqlite_store_atomically``: a work directory's store exists whole or not at all.
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
import shutil
import time
import uuid
from pathlib import Path
from urllib.parse import quote as url_quote

from mlflow.entities import Run
from mlflow.exceptions import MlflowException
from mlflow.tracking import MlflowClient

from ablate import vocab
from ablate.machine_cache import cache_dir

# Artifact downloads (episode records, resume) would otherwise draw tqdm bars on the terminal.
os.environ.setdefault("MLFLOW_ENABLE_ARTIFACTS_PROGRESS_BAR", "false")
# Against a tracking server, MLflow prints two "View run ... at" lines to stdout each time a
# run ends (and fetches the run to do so): dozens of lines through ablate's progress display.
# `ablate ui STUDY` gives the one link that matters, the study's run comparison.
os.environ.setdefault("MLFLOW_SUPPRESS_PRINTING_URL_TO_STDOUT", "true")

log = logging.getLogger(__name__)

# MLflow 3's UI picks an experiment's landing page from this tag.
EXPERIMENT_KIND_TAG = "mlflow.experimentKind"
EXPERIMENT_KIND = "custom_model_development"


def search_runs(client: MlflowClient, experiment_ids: list[str], filter_string: str) -> list[Run]:
    """All active runs matching the filter in these experiments, oldest first (all pages)."""
    if not experiment_ids:
        return []
    runs: list[Run] = []
    token = None
    while True:
        page = client.search_runs(experiment_ids, filter_string, max_results=1000, page_token=token)
        runs.extend(page)
        token = page.token
        if not token:
            return sorted(runs, key=lambda r: (r.info.start_time or 0, r.info.run_id))


def search_all_runs(client: MlflowClient, filter_string: str) -> list[Run]:
    """``search_runs`` over every experiment of the store."""
    return search_runs(client, all_experiment_ids(client), filter_string)


def all_experiment_ids(client: MlflowClient) -> list[str]:
    return [e.experiment_id for e in client.search_experiments()]


def get_or_create_experiment(
    client: MlflowClient, study: str, artifact_location: str | None, create: bool = True
) -> str | None:
    """The study's experiment id.

    With ``create`` (a driver, or ``ablate ui``): a deleted experiment is restored, an older
    one tagged as model training, a missing one created (a driver that loses the race to
    create it uses the winner's). Without: only read, and a deleted experiment is no study
    (``ablate status`` and ``ablate plan`` never write to the store).
    """
    exp = client.get_experiment_by_name(study)
    if not create:
        return exp.experiment_id if exp is not None and exp.lifecycle_stage == "active" else None
    if exp is None:
        try:
            return client.create_experiment(
                study,
                artifact_location=artifact_location,
                tags={EXPERIMENT_KIND_TAG: EXPERIMENT_KIND},
            )
        except MlflowException as e:
            if e.error_code != "RESOURCE_ALREADY_EXISTS":
                raise
            exp = client.get_experiment_by_name(study)
            assert exp is not None
    if exp.lifecycle_stage == "deleted":
        client.restore_experiment(exp.experiment_id)
    if exp.tags.get(EXPERIMENT_KIND_TAG) != EXPERIMENT_KIND:
        client.set_experiment_tag(exp.experiment_id, EXPERIMENT_KIND_TAG, EXPERIMENT_KIND)
    return exp.experiment_id


# MLflow 3.x's UI opens every page in its GenAI view ("Send your first trace") unless the page's
# URL asks for the model-training one; the experiment tag above does not change that (the UI's
# workflow selector decides). Every URL ablate prints asks for it.
MODEL_TRAINING_VIEW = "workflowType=machine_learning"


def home_url(base_url: str) -> str:
    """The UI's experiment list, in the model-training view."""
    return f"{base_url}/#/experiments?{MODEL_TRAINING_VIEW}"


def experiment_url(base_url: str, experiment_id: str) -> str:
    """An experiment's runs table, in the model-training view."""
    return f"{base_url}/#/experiments/{experiment_id}/runs?{MODEL_TRAINING_VIEW}"


def comparison_url(client: MlflowClient, base_url: str, study: str) -> str:
    """The UI's run-comparison page for every trained run of the study (its experiment page
    when it has none yet), in the model-training view."""
    runs = search_runs(client, all_experiment_ids(client), f"tags.`{vocab.TAG_STUDY}` = '{study}'")
    trained = [r for r in runs if r.data.tags.get(vocab.TAG_KIND) == vocab.KIND_RUN]
    if not trained:
        exp = client.get_experiment_by_name(study)
        return experiment_url(base_url, exp.experiment_id) if exp else home_url(base_url)
    ids = json.dumps([r.info.run_id for r in trained], separators=(",", ":"))
    exps = json.dumps(sorted({r.info.experiment_id for r in trained}), separators=(",", ":"))
    return (
        f"{base_url}/#/compare-runs?runs={url_quote(ids)}&experiments={url_quote(exps)}"
        f"&{MODEL_TRAINING_VIEW}"
    )


def create_sqlite_store_atomically(tracking_uri: str) -> None:
    """Build a missing sqlite store beside its final name and rename it into place.

    MLflow creates a fresh store's tables and migrations on first use, which takes seconds
    (6.5 s on a loaded 2-core machine, over 15 s at worst). A driver killed meanwhile left a
    half-made ``mlflow.db`` that no later command could open ("table ... already exists",
    found by bench/kill_soak.py). Built under a temporary name instead, the store either
    exists whole or not at all; a killed builder's leftover is removed by the next one.

    The migrations run once per machine and MLflow version: later stores are a copy of that
    empty store (``_empty_store``) with its one path-bearing row, the Default experiment's
    artifact location, rewritten to this store's. A copy that cannot be made is built afresh.
    """
    if not tracking_uri.startswith("sqlite:///"):
        return
    path = Path(tracking_uri.removeprefix("sqlite:///"))
    if _whole(path):
        return
    from filelock import FileLock

    path.parent.mkdir(parents=True, exist_ok=True)
    with FileLock(str(path.with_name(f".{path.name}.create.lock"))):
        if _whole(path):
            return
        if path.exists():  # 0 bytes: no store at all; say so, then make one in its place
            log.warning(
                "warning: %s was an empty file (0 bytes), not a tracking store: replaced by a "
                "new store; runs are read again from their run directories (checkpoints resume, "
                "the rest train); `ablate import DIR` brings back a study's run records",
                path,
            )
        for stale in path.parent.glob(f".{path.name}.creating-*"):
            stale.unlink(missing_ok=True)
        tmp = path.with_name(f".{path.name}.creating-{os.getpid()}")
        artifacts = path.parent / "artifacts"
        if not _copy_empty_store(tmp, artifacts):
            _build_empty_store(tmp, artifacts)
        os.replace(tmp, path)
        _fsync_dir(path.parent)


def _whole(path: Path) -> bool:
    """The store file exists and is a store (a damaged one is a WorkdirError naming it)."""
    from ablate.workdir import EMPTY, WorkdirError, damaged_store_message, sqlite_store_problem

    if not path.exists():
        return False
    problem = sqlite_store_problem(path)
    if problem == EMPTY:
        return False
    if problem is not None:
        raise WorkdirError(damaged_store_message(path, problem))
    return True


def _build_empty_store(path: Path, artifact_root: Path) -> None:
    """MLflow's own creation: every table and migration, the Default experiment (id 0)."""
    from mlflow.store.tracking.sqlalchemy_store import SqlAlchemyStore

    store = SqlAlchemyStore(f"sqlite:///{path}", str(artifact_root))
    store.engine.dispose()
    with path.open("rb") as f:
        os.fsync(f.fileno())


def _empty_store() -> Path | None:
    """This machine's empty store for this MLflow, SQLAlchemy and SQLite (built on first use;
    None where the cache directory cannot be written)."""
    import sqlite3

    import mlflow
    import sqlalchemy

    key = f"{mlflow.__version__}-sqlalchemy{sqlalchemy.__version__}-sqlite{sqlite3.sqlite_version}"
    path = cache_dir() / f"mlflow-empty-store-{key}.db"
    tmp = path.with_name(f".{path.name}.{os.getpid()}-{uuid.uuid4().hex[:8]}")
    try:
        if path.exists():
            return path
        path.parent.mkdir(parents=True, exist_ok=True)
        _build_empty_store(tmp, path.parent / "unused-artifacts")
        os.replace(tmp, path)
    except Exception:  # any failure here (a read-only home, sqlite on NFS): build in place
        with contextlib.suppress(OSError):
            tmp.unlink(missing_ok=True)
        return None
    return path


def _copy_empty_store(dest: Path, artifact_root: Path) -> bool:
    """``dest`` as a copy of the machine's empty store, its Default experiment now this
    store's (artifact location, creation time); False when no copy could be made."""
    import sqlite3

    from mlflow.utils.uri import append_to_uri_path

    template = _empty_store()
    if template is None:
        return False
    try:
        shutil.copyfile(template, dest)
        now = int(time.time() * 1000)
        with contextlib.closing(sqlite3.connect(dest)) as db, db:
            changed = db.execute(
                "UPDATE experiments SET artifact_location = ?, creation_time = ?,"
                " last_update_time = ? WHERE experiment_id = 0",
                (append_to_uri_path(str(artifact_root), "0"), now, now),
            ).rowcount
        if changed != 1:
            raise sqlite3.DatabaseError("the empty store has no Default experiment")
        with dest.open("rb") as f:
            os.fsync(f.fileno())
    except (OSError, sqlite3.Error):
        dest.unlink(missing_ok=True)
        return False
    return True


def _fsync_dir(directory: Path) -> None:
    fd = os.open(directory, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)
