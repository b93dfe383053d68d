"""A run's state as one attempt sees it: a local directory to train in, backed by storage.

Training (``core_policy.train``) reads and writes plain files: ``latest.ckpt`` (with the
generation before it, ``previous.ckpt``) and the event journal ``events.jsonl``, which records
each generation's sha256 before that generation becomes the latest
(:mod:`ablate.execution.journal`). Before training starts, a damaged latest generation is set
aside for the previous one, or for none (:func:`~ablate.execution.journal.settle_generations`);
what was given up is the state's ``recovery`` note, which the worker logs and the driver tags.

With local storage that directory *is* ``<storage>/runs/<key>``, under a file lock. With an
object store it is a fresh scratch directory on the worker's node, and storage holds:

- ``events.jsonl``, the journal: the one object that says what the run's state is. It is only
  ever written with ``If-Match`` on the ETag its writer last saw (``If-None-Match: *`` when
  new). Each attempt starts by reading it and writing it back with a ``holder`` record of its
  own, so its ETag changes at every takeover: from then on a stale holder (paused, partitioned)
  cannot write it, whatever its lease thinks.
- ``ckpt/<epoch>-<attempt>/latest.ckpt``: checkpoint generations under keys no other attempt
  uses, named by the journal's checkpoint records. A stale holder's upload lands under a key
  nobody reads; a generation is only the run's once a journal naming it was written.

After each checkpoint the attempt uploads the new generation, then the journal naming it, then
deletes the generations no longer named (the last two are kept). A retry on another node
downloads the journal and the two generations it names, and resumes from there. Every write
happens under the run's lease (:mod:`ablate.execution.lease`), checked right before it.

Demo caches are not run state: each node keeps its own, digest-keyed and validated
(``core_policy.envs.replay_zarr.build_cached``), built where absent, at the driver's
``<workdir>/data`` path or ``$ABLATE_NODE_CACHE`` when that is set on the node.
"""

from __future__ import annotations

import os
import shutil
import socket
import tempfile
import uuid
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

from ablate.execution.journal import CHECKPOINT, PREVIOUS, Journal, settle_generations
from ablate.execution.lease import Lease, LeaseLostError, hold_run
from ablate.storage import PreconditionFailed, Store, is_local

__all__ = ["CHECKPOINT", "JOURNAL", "PREVIOUS", "RunState", "open_run_state", "stored_checkpoint"]

JOURNAL = "events.jsonl"
GENERATIONS = "ckpt"  # the object-store prefix of checkpoint generations (see the docstring)


def node_cache(driver_cache: str | Path) -> Path:
    """Where this node keeps demo caches: ``$ABLATE_NODE_CACHE``, else the driver's path."""
    return Path(os.environ.get("ABLATE_NODE_CACHE") or driver_cache)


@dataclass
class RunState:
    location: str  # <storage>/runs/<key>: a path or a URI
    dir: Path  # the local directory training uses
    lease: Lease
    recovery: str | None = None  # what settling the generations gave up (None: nothing)
    token: str = field(default_factory=lambda: uuid.uuid4().hex[:12])  # this attempt's id
    journal_etag: str | None = None  # object stores: the journal's ETag as this attempt left it

    @property
    def remote(self) -> bool:
        return not is_local(self.location)

    @property
    def journal_path(self) -> Path:
        return self.dir / JOURNAL

    @property
    def journal(self) -> Journal:
        return Journal(self.journal_path)

    def record_checkpoint(self, epoch: int, sha256: str) -> None:
        """The Checkpointer's record hook: the journal names a generation before it is used."""
        record: dict[str, object] = {"type": "checkpoint", "step": epoch, "sha256": sha256}
        if self.remote:
            record["object"] = f"{GENERATIONS}/{epoch:06d}-{self.token}/{CHECKPOINT}"
        self.journal.append(record)

    def on_checkpoint(self, epoch: int, path: Path) -> None:
        """After ``path`` was written locally: make it (and the journal) durable in storage."""
        self.lease.check()
        if not self.remote:
            return
        store = Store(self.location)
        names = [str(r["object"]) for r in self.journal.checkpoints() if r.get("object")]
        store.upload(path, names[-1])  # under its own key: invisible until the journal names it
        self.commit_journal(store)
        for name in store.names(GENERATIONS):
            if name not in names[-2:]:
                store.delete(name)  # older generations, and uploads of stale attempts

    def sync_journal(self) -> None:
        """After an evaluation: on object storage, write the journal now. The checkpoint of an
        evaluated epoch is written before the evaluation, so without this a resume on another
        node would not know the evaluation was done, and would do it again."""
        if self.remote:
            self.commit_journal(Store(self.location))

    def commit_journal(self, store: Store) -> None:
        """Write the journal over the version this attempt last saw, or stop: LeaseLostError."""
        self.lease.check()
        try:
            self.journal_etag = store.write(
                JOURNAL, self.journal_path.read_bytes(), self.journal_etag
            )
        except PreconditionFailed as e:
            raise LeaseLostError(f"another attempt took over run state {self.location}") from e

    def checkpoint_url(self, local: Path | None) -> str | None:
        """What the driver logs to MLflow: the storage copy of the final checkpoint, with the
        checksum the journal recorded (the driver checks its download against it)."""
        if local is None or not local.is_file():
            return None
        if not self.remote:
            return str(local)
        last = self.journal.checkpoints()[-1]
        return f"{Store(self.location).url(str(last['object']))}#sha256={last['sha256']}"


def stored_checkpoint(location: str) -> str | None:
    """The name, within ``location``'s store, of the latest checkpoint generation its journal
    names (what a reader of storage should load); None before the first checkpoint."""
    store = Store(location)
    got = store.read(JOURNAL)
    if got is None:
        return CHECKPOINT if store.exists(CHECKPOINT) else None  # a run from before generations
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / JOURNAL
        path.write_bytes(got[0])
        named = [str(r["object"]) for r in Journal(path).checkpoints() if r.get("object")]
    return named[-1] if named else None


def _download(state: RunState) -> None:
    """Take over the run's state in storage: read the journal, write it back with this
    attempt's holder record (the fence, retried if another write slipped in), then download
    the generations it names. A journal from before generations names none: the fixed
    ``latest.ckpt`` is read instead."""
    store = Store(state.location)
    for _ in range(5):
        got = store.read(JOURNAL)
        data, state.journal_etag = got if got is not None else (b"", None)
        state.journal_path.write_bytes(data)
        state.journal.append(
            {"type": "holder", "step": 0, "token": state.token, "host": socket.gethostname()}
        )
        state.lease.check()
        try:
            state.journal_etag = store.write(
                JOURNAL, state.journal_path.read_bytes(), state.journal_etag
            )
            break
        except PreconditionFailed:
            continue  # written between our read and write (a stale holder's last commit)
    else:
        raise LeaseLostError(f"run state {state.location} keeps changing under its lease")
    named = [str(r["object"]) for r in state.journal.checkpoints() if r.get("object")]
    if not named:
        store.download(CHECKPOINT, state.dir / CHECKPOINT)
        return
    store.download(named[-1], state.dir / CHECKPOINT)
    if len(named) > 1:
        store.download(named[-2], state.dir / PREVIOUS)


@contextmanager
def open_run_state(location: str) -> Iterator[RunState]:
    """Hold the run's lease and give it a local directory holding its latest sound state."""
    with hold_run(location) as lease:
        if is_local(location):
            state = RunState(location, Path(location), lease)
            state.recovery = settle_generations(state.dir, state.journal)
            yield state
            return
        scratch = Path(tempfile.mkdtemp(prefix="ablate-run-"))
        try:
            state = RunState(location, scratch, lease)
            _download(state)
            state.recovery = settle_generations(state.dir, state.journal)
            yield state
        finally:
            shutil.rmtree(scratch, ignore_errors=True)
