"""MLflow bookkeeping: a study is an experiment with one parent run, a RunSpec is a child run.

Only the driver process touches MLflow (workers stream their metrics back), so any number of
parallel runs never contend for the sqlite file and remote workers need no database access.
Every tag and metric name comes from :mod:`ablate.vocab`, the contract with the readers.

Logging is idempotent per (metric, step) and per episode row (:mod:`ablate.tracking.run_log`
remembers what each open run holds): a resumed run replays its journal without duplicates.
Every tag passes through :func:`ablate.redact.redact`: a tracking URI's password in a command
line is never recorded.

A driver writes only while it holds its study's lease in the store (:meth:`Tracker.hold`,
:mod:`ablate.tracking.study_lease`): every write checks it first, so a driver that was paused
or cut off past the lease's ttl, and may have been taken over, stops instead of writing into
runs another driver now owns.
"""

from __future__ import annotations

import json
import shlex
import socket
import sys
import tempfile
import time
from collections.abc import Iterable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import yaml
from mlflow.entities import Metric, Param, Run, RunTag
from mlflow.tracking import MlflowClient

from ablate import vocab
from ablate.plan.runs import RunSpec
from ablate.redact import redact
from ablate.spec.loading import dump_spec
from ablate.spec.models import StudySpec
from ablate.storage import fetch
from ablate.tracking import store as store
from ablate.tracking.reader import flatten
from ablate.tracking.results import RunArtifacts
from ablate.tracking.run_log import RunLog, episodes_artifact
from ablate.tracking.study_lease import StudyLease, study_holder
from ablate.workdir import Workdir

_BATCH = 900  # MLflow accepts at most 1000 entities per log_batch
_STATUS = {"FINISHED": "finished", "RUNNING": "running", "FAILED": "failed", "KILLED": "killed"}


def _now() -> int:
    return int(time.time() * 1000)


def run_tags(run: RunSpec) -> dict[str, str]:
    return {
        vocab.TAG_KIND: vocab.KIND_RUN,
        vocab.TAG_STUDY: run.study,
        vocab.TAG_VARIANT: run.variant,
        vocab.TAG_AXIS: run.axis,
        vocab.TAG_RUN_KEY: run.run_key,
        vocab.TAG_SEED: str(run.seed),
        vocab.TAG_TASK: run.task,
        vocab.TAG_PARAMS: str(run.params),
        vocab.TAG_CPUS: str(run.resources.cpus),
    }


class CheckpointMissingError(RuntimeError):
    """A finished run's checkpoint is not where its worker said (storage the driver cannot see)."""


class Tracker:
    """Reads and writes ablate's runs in one MLflow store (the work directory's by default)."""

    def __init__(self, workdir: Workdir) -> None:
        self.workdir = workdir
        store.create_sqlite_store_atomically(workdir.tracking_uri)
        self.client = MlflowClient(tracking_uri=workdir.tracking_uri)
        self._log = RunLog(self.client)
        self._lease: StudyLease | None = None
        self._prior_attempts: dict[str, int] = {}  # run id -> launches by earlier drivers

    @staticmethod
    def store_exists(workdir: Workdir) -> bool:
        """False for a fresh work directory: read-only commands then need not create a store."""
        return workdir.store_exists

    # ---------------------------------------------------------------- study level
    def experiment_id(self, study: str, create: bool = False) -> str | None:
        location = None
        if self.workdir.tracking_uri_override is None:
            location = (self.workdir.artifact_root / study).as_uri()
        return store.get_or_create_experiment(self.client, study, location, create=create)

    @contextmanager
    def hold(self, study: str) -> Iterator[StudyLease]:
        """Hold the study's lease in the store while driving it: raises StudyBusyError naming
        the holder when another live driver holds it; from here on every write checks it."""
        exp_id = self.experiment_id(study, create=True)
        assert exp_id is not None
        with StudyLease(self.client, study, exp_id, self.workdir.root) as lease:
            self._lease = lease
            try:
                yield lease
            finally:
                self._lease = None

    def held_elsewhere(self, study: str) -> bool:
        """True while a live driver holds ``study`` in the store (read-only)."""
        holder = study_holder(self.client, study)
        return holder is not None and holder.live()

    def begin_study(self, spec: StudySpec) -> tuple[str, str]:
        """(experiment id, parent run id); the parent is reused across invocations."""
        self._guard()
        exp_id = self.experiment_id(spec.name, create=True)
        assert exp_id is not None
        tags = {
            vocab.TAG_KIND: vocab.KIND_STUDY,
            vocab.TAG_STUDY: spec.name,
            vocab.TAG_BASELINE: spec.baseline,
            vocab.TAG_METHOD: spec.method,
            vocab.TAG_CHECKPOINT_RULE: spec.eval.checkpoint,
            vocab.TAG_BENCHMARK: spec.benchmark.name,
            vocab.TAG_TRAINING: spec.training,
            vocab.TAG_VARIANTS: json.dumps([v.name for v in spec.variants]),
            vocab.TAG_SPEC_DIGEST: vocab.spec_digest(spec),
            vocab.TAG_COMMAND: command_line(),
        }
        if spec.description:
            tags["mlflow.note.content"] = spec.description
        parents = self._search([exp_id], f"tags.`{vocab.TAG_KIND}` = '{vocab.KIND_STUDY}'")
        if parents:
            parent_id = parents[-1].info.run_id
            self.client.update_run(parent_id, status="RUNNING")
        else:
            parent_id = self.client.create_run(exp_id, run_name=spec.name).info.run_id
        self._tags(parent_id, tags)
        self.client.log_text(parent_id, dump_spec(spec), vocab.ARTIFACT_SPEC)
        stopped = self._lease.took_over if self._lease is not None else None
        if stopped is not None:  # it never reached end_study: its wall, to its last heartbeat
            wall = max(0.0, stopped.heartbeat - stopped.since)
            self.client.log_metric(parent_id, vocab.METRIC_STUDY_WALL, wall, step=0)
        return exp_id, parent_id

    def end_study(self, parent_id: str, status: str, wall_s: float | None = None) -> None:
        """Close the parent; wall_s (this invocation's wall time) adds one point to its
        study/wall_s history, so a resumed study's provenance sums every invocation."""
        self._guard()
        if wall_s is not None:
            self.client.log_metric(parent_id, vocab.METRIC_STUDY_WALL, wall_s, step=0)
        self.client.set_terminated(parent_id, status=status)

    def mark_stale(self, exp_id: str) -> list[str]:
        """RUNNING runs left by a driver that died: mark them KILLED (the caller holds the lock)."""
        self._guard()
        stale = self._search([exp_id], "attributes.status = 'RUNNING'")
        for run in stale:
            if run.data.tags.get(vocab.TAG_KIND) == vocab.KIND_RUN:
                self._tags(run.info.run_id, {vocab.TAG_ERROR: "driver stopped while running"})
            self.client.set_terminated(run.info.run_id, status="KILLED")
        return [r.info.run_name or r.info.run_id for r in stale]

    # ---------------------------------------------------------------- lookups
    def study_runs(self, exp_id: str) -> dict[tuple[str, str, int, str], Run]:
        """(variant, task, seed, run_key) -> the child run (the latest if several)."""
        out: dict[tuple[str, str, int, str], Run] = {}
        for run in self._search([exp_id], f"tags.`{vocab.TAG_KIND}` = '{vocab.KIND_RUN}'"):
            t = run.data.tags
            out[
                (
                    t[vocab.TAG_VARIANT],
                    t[vocab.TAG_TASK],
                    int(t[vocab.TAG_SEED]),
                    t[vocab.TAG_RUN_KEY],
                )
            ] = run
        return out

    def finished_by_key(self) -> dict[str, Run]:
        """run_key -> a FINISHED trained run anywhere in the store (originals preferred)."""
        exp_ids = store.all_experiment_ids(self.client)
        flt = f"tags.`{vocab.TAG_KIND}` = '{vocab.KIND_RUN}' and attributes.status = 'FINISHED'"
        out: dict[str, Run] = {}
        for run in self._search(exp_ids, flt) if exp_ids else []:
            key = run.data.tags[vocab.TAG_RUN_KEY]
            if key not in out or vocab.TAG_SOURCE_RUN in out[key].data.tags:
                out[key] = run
        return out

    # ---------------------------------------------------------------- child runs
    def start_run(
        self, exp_id: str, parent_id: str, run: RunSpec, existing: Run | None, attempt: int
    ) -> str:
        """Create the child run, or re-open an interrupted one so its history continues."""
        self._guard()
        if existing is not None:
            run_id = existing.info.run_id
            self.client.update_run(run_id, status="RUNNING")
            self._log.load(existing)
            tags = existing.data.tags
            # Launched again: the earlier launches count, and their error is history now.
            self._prior_attempts[run_id] = int(tags.get(vocab.TAG_ATTEMPTS) or 1) if attempt else 0
            if tags.get(vocab.TAG_ERROR):
                self._tags(run_id, {vocab.TAG_PREVIOUS_ERROR: tags[vocab.TAG_ERROR]})
                self.client.delete_tag(run_id, vocab.TAG_ERROR)
        else:
            tags = {**run_tags(run), "mlflow.parentRunId": parent_id}
            run_id = self.client.create_run(exp_id, run_name=run.name, tags=tags).info.run_id
            self._log.start_empty(run_id)
            params = [Param(k, v) for k, v in flatten(run.identity()).items()]
            for i in range(0, len(params), 100):
                self.client.log_batch(run_id, params=params[i : i + 100])
            config = yaml.safe_dump({"name": run.name, **run.identity()}, sort_keys=False)
            self.client.log_text(run_id, config, vocab.ARTIFACT_CONFIG)
            self._prior_attempts[run_id] = 0
        self.note_attempt(run_id, attempt)
        return run_id

    def note_attempt(self, run_id: str, attempt: int) -> None:
        """``attempt``: this driver's launch count of the run; the tag counts every launch,
        earlier drivers' included (a resumed run's first launch here is its second)."""
        self._tags(run_id, {vocab.TAG_ATTEMPTS: str(self._prior_attempts.get(run_id, 0) + attempt)})

    def log_metrics(self, run_id: str, metrics: dict[str, float], step: int) -> None:
        ts = _now()
        self._log_points(run_id, [Metric(k, float(v), ts, step) for k, v in metrics.items()])

    def _log_points(self, run_id: str, points: list[Metric]) -> None:
        """Log the points whose (key, step) the run does not hold yet; the first value wins."""
        self._guard()
        new = self._log.new_points(run_id, points)
        for i in range(0, len(new), _BATCH):
            self.client.log_batch(run_id, metrics=new[i : i + _BATCH])

    def log_eval(
        self,
        run_id: str,
        epoch: int,
        success: dict[str, float],
        episodes: dict[str, int],
        rows: Iterable[dict[str, Any]] = (),
    ) -> None:
        """Per-task success (and episode counts) at ``epoch``, their mean, and episode rows."""
        metrics: dict[str, float] = {}
        for task, value in success.items():
            metrics[vocab.METRIC_TASK_SUCCESS.format(task=task)] = value
            metrics[vocab.METRIC_TASK_EPISODES.format(task=task)] = float(episodes.get(task, 0))
        if success:
            metrics[vocab.METRIC_SUCCESS] = sum(success.values()) / len(success)
        self.log_metrics(run_id, metrics, epoch)
        for e, table in self._log.add_rows(run_id, rows).items():  # this evaluation's table
            self._guard()  # (and any a replay extended)
            self.client.log_text(run_id, json.dumps(table), episodes_artifact(e))

    def log_mechanism(self, run_id: str, values: dict[str, float], epoch: int) -> None:
        """The mechanism probe's values at ``epoch``, each as ``mech/<name>``."""
        prefix = vocab.METRIC_MECHANISM_PREFIX
        self.log_metrics(run_id, {prefix + k: float(v) for k, v in values.items()}, epoch)

    def set_tags(self, run_id: str, tags: dict[str, str]) -> None:
        self._tags(run_id, tags)

    def finish_run(
        self, run_id: str, checkpoint: str | None, resumed_from: int, host: str | None = None
    ) -> None:
        """FINISHED, with the final checkpoint as an artifact.

        ``checkpoint`` is where the worker left it in storage: a local path, or a URI
        (``s3://...``) that is read from there, so the artifact reaches MLflow whether or not
        this machine can see the worker's disk. A checkpoint missing from storage is an error,
        not a silently incomplete run.
        """
        tags = {vocab.TAG_HOST: host or socket.gethostname()}
        if resumed_from:
            tags[vocab.TAG_RESUMED_FROM] = str(resumed_from)
        self._tags(run_id, tags)
        if self.client.get_run(run_id).data.tags.get(vocab.TAG_ERROR):  # a retry that succeeded
            self.client.delete_tag(run_id, vocab.TAG_ERROR)
        if checkpoint:
            with tempfile.TemporaryDirectory() as tmp:
                local = fetch(checkpoint, Path(tmp))
                self._guard()
                if local is None:
                    raise CheckpointMissingError(
                        f"the final checkpoint {checkpoint} cannot be read from the driver; "
                        f"give every node and the driver one --storage (e.g. s3://bucket/dir)"
                    )
                self.client.log_artifact(run_id, str(local), vocab.ARTIFACT_CHECKPOINT_DIR)
        self._guard()
        self.client.set_terminated(run_id, status="FINISHED")
        self._log.forget(run_id)

    def fail_run(self, run_id: str, error: str, status: str = "FAILED") -> None:
        self._tags(run_id, {vocab.TAG_ERROR: error[-4000:]})
        self._guard()
        self.client.set_terminated(run_id, status=status)
        self._log.forget(run_id)

    def copy_run(
        self, exp_id: str, parent_id: str, run: RunSpec, source: Run, existing: Run | None
    ) -> str:
        """A child run in this study holding a finished run's results (same key, no training)."""
        run_id = self.start_run(exp_id, parent_id, run, existing, attempt=0)
        src = source.info.run_id
        origin = source.data.tags.get(vocab.TAG_SOURCE_RUN, src)
        origin_study = source.data.tags.get(
            vocab.TAG_SOURCE_STUDY, source.data.tags[vocab.TAG_STUDY]
        )
        self._tags(run_id, {vocab.TAG_SOURCE_RUN: origin, vocab.TAG_SOURCE_STUDY: origin_study})
        for key in source.data.metrics:
            history = self.client.get_metric_history(src, key)
            self._log_points(run_id, [Metric(m.key, m.value, m.timestamp, m.step) for m in history])
        with tempfile.TemporaryDirectory() as tmp:
            try:  # the episode tables in the source's layout (old runs: one episodes.json)
                artifacts = RunArtifacts(self.client, src)
                names = artifacts.episode_tables()
            except Exception:  # the source may predate the artifact; metrics are what count
                names = []
            if names:  # and its recorded rollouts: a report's rollouts.md lists every run's
                from ablate.tracking.rollouts import rollout_artifacts

                names += rollout_artifacts(self.client, src)
            for name in names:
                local = str(artifacts.download(name, tmp))
                folder = str(Path(name).parent)
                self._guard()
                self.client.log_artifact(run_id, local, None if folder == "." else folder)
        carried = (vocab.TAG_RESUMED_FROM, vocab.TAG_HOST)
        self._tags(
            run_id,
            {
                tag: value
                for tag, value in source.data.tags.items()
                if tag in carried or tag.startswith(vocab.TAG_ENV_PREFIX)
            },
        )
        self._guard()
        self.client.set_terminated(run_id, status="FINISHED")
        return run_id

    # ---------------------------------------------------------------- read-only views
    def statuses(self, study: str, runs: list[RunSpec], live: bool) -> list[str]:
        """Per planned run: finished | running | failed | killed | cached | pending.

        ``cached``: finished in another study or by a same-config variant (copied, not
        trained); ``killed``: interrupted (also a RUNNING run whose driver is gone: not
        ``live`` here, and no live driver holds the study's lease in the store); both kinds
        resume or copy on the next ``ablate run``. Reads only.
        """
        exp_id = self.experiment_id(study)
        live = live or (exp_id is not None and self.held_elsewhere(study))
        existing = self.study_runs(exp_id) if exp_id else {}
        finished = self.finished_by_key()
        out = []
        for run in runs:
            slot = existing.get((run.variant, run.task, run.seed, run.run_key))
            if slot is not None:
                status = slot.info.status
                if status == "RUNNING":
                    out.append("running" if live else "killed")
                else:
                    out.append(_STATUS.get(status, "pending"))
            else:
                out.append("cached" if run.run_key in finished else "pending")
        return out

    # ---------------------------------------------------------------- helpers
    def _guard(self) -> None:
        """Before every write: StudyLeaseLost once this driver no longer holds its study."""
        if self._lease is not None:
            self._lease.check()

    def _tags(self, run_id: str, tags: dict[str, str]) -> None:
        """Set tags, each value redacted: tags are what every reader of the store sees."""
        self._guard()
        batch = [RunTag(k, redact(str(v))) for k, v in tags.items()]
        self.client.log_batch(run_id, tags=batch)

    def _search(self, exp_ids: list[str], flt: str) -> list[Run]:
        return store.search_runs(self.client, exp_ids, flt)


def command_line() -> str:
    """This process's command line as a user would type it (`ablate ...` for the CLI), its
    credentials redacted: it is recorded as a tag and published in provenance.json."""
    argv = list(sys.argv)
    if argv and Path(argv[0]).name in ("ablate", "__main__.py"):
        argv[0] = "ablate"
    return redact(shlex.join(argv))
