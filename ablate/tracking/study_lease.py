"""The study's lease in the tracking store: one driver per study, wherever the drivers run.

The runs of a study live in the tracking store, so the right to drive it must live there too:
two drivers on two machines (or in two work directories) against one MLflow server each hold
their own work directory's file lock, and without this the second would mark the first's live
runs KILLED and write into them. MLflow has no compare-and-set, but experiment names are
unique (a database constraint, also through a tracking server), and a deleted experiment keeps
its name. So:

- **claim**: generation ``n`` of a study's lease is the experiment named
  ``.ablate-lease/<study>/<n>``. A driver takes generation ``n + 1`` by creating that
  experiment, with its holder record as a tag: of two racing drivers exactly one succeeds. The
  claim is deleted at once (hidden from the UI; its name stays taken).
- **heartbeat**: the holder writes its record (``Holder``: host, pid, work directory, since,
  heartbeat, ttl) as the study experiment's tag ``ablate.lease.<n>`` every ttl/3. Only the
  holder of generation ``n`` writes that key, so no two drivers overwrite each other.
- **takeover**: a holder whose heartbeat is older than *its own* ttl (the one in its record),
  that released the lease, or that ran on this machine and is gone (its pid is dead, or it
  used this work directory, whose file lock the caller now holds) is stale; the next driver
  claims the next generation. A stopped holder never logged its wall time; its record still
  says how long it drove (``since`` to its last ``heartbeat``), kept as :attr:`StudyLease.took_over`
  for the tracker to log.
- **fencing**: a holder whose last successful renewal is ``ttl - margin`` old (paused,
  partitioned, starved) treats the lease as lost before anyone may take it over, and writes
  nothing more (:meth:`StudyLease.check`, called by the tracker before every write).

Wall clocks of the drivers' machines are compared (a holder's heartbeat against a
contender's now): they must agree to well within the ttl (NTP does). ``$ABLATE_STUDY_LEASE_TTL_S``
sets the ttl a driver writes (default 60 s): how long a killed driver on another machine
keeps its study before another driver may take it over.
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
import socket
import threading
import time
import uuid
from dataclasses import asdict, dataclass, replace
from datetime import UTC, datetime
from pathlib import Path

from mlflow.exceptions import MlflowException
from mlflow.tracking import MlflowClient

from ablate.workdir import StudyBusyError

log = logging.getLogger(__name__)

TAG_PREFIX = "ablate.lease."  # + generation, on the study's experiment: the holder's record
CLAIM_PREFIX = ".ablate-lease"  # experiment names .ablate-lease/<study>/<generation>
CLAIM_TAG = "ablate.lease"  # the claimant's record, on its claim experiment
DEFAULT_TTL_S = 60.0
MARGIN_SHARE = 0.25  # a holder stops once its last good renewal is (1 - this) ttl old
_CLAIM_TRIES = 5


class StudyLeaseLost(StudyBusyError):
    """This driver no longer holds its study (paused or cut off past the ttl, or taken over):
    it stops before writing anything more into the store."""


def lease_ttl() -> float:
    """The ttl this driver writes into its lease ($ABLATE_STUDY_LEASE_TTL_S, default 60 s)."""
    try:
        return max(0.5, float(os.environ.get("ABLATE_STUDY_LEASE_TTL_S", DEFAULT_TTL_S)))
    except ValueError:
        return DEFAULT_TTL_S


def machine_id() -> str:
    """This machine's identity: /etc/machine-id where there is one, else the host name (two
    containers may share a host name; they never share a machine id)."""
    for path in ("/etc/machine-id", "/var/lib/dbus/machine-id"):
        with contextlib.suppress(OSError):
            text = Path(path).read_text().strip()
            if text:
                return text
    return socket.gethostname()


@dataclass(frozen=True)
class Holder:
    """Who holds (or held) a study: what the refusal names and what the takeover rule reads."""

    generation: int
    id: str
    host: str
    machine: str
    pid: int
    workdir: str
    since: float  # unix seconds
    heartbeat: float  # unix seconds of the last renewal
    ttl_s: float
    released: bool = False

    def to_json(self) -> str:
        return json.dumps(asdict(self), sort_keys=True)

    @classmethod
    def parse(cls, text: str | None) -> Holder | None:
        """A record as written by :meth:`to_json`; None for anything else."""
        try:
            raw = json.loads(text or "")
            return cls(**{k: raw[k] for k in cls.__dataclass_fields__ if k in raw})
        except (ValueError, TypeError, KeyError):
            return None

    def age(self, now: float | None = None) -> float:
        return (time.time() if now is None else now) - self.heartbeat

    def live(self, now: float | None = None) -> bool:
        """Released or silent for a whole ttl: not live (whatever else is true)."""
        return not self.released and self.age(now) <= self.ttl_s

    def gone_here(self, workdir: Path) -> bool:
        """Ran on this machine and is gone: in ``workdir`` (whose file lock the caller holds),
        or its pid no longer runs."""
        if self.machine != machine_id():
            return False
        if Path(self.workdir) == workdir:
            return True
        try:
            os.kill(self.pid, 0)
        except ProcessLookupError:
            return True
        except PermissionError:  # another user's live process
            return False
        return False

    def describe(self) -> str:
        since = datetime.fromtimestamp(self.since, UTC).strftime("%Y-%m-%d %H:%M:%S UTC")
        return (
            f"host {self.host}, pid {self.pid}, workdir {self.workdir}, since {since} "
            f"(last heartbeat {max(0.0, self.age()):.0f}s ago, ttl {self.ttl_s:g}s)"
        )


def claim_name(study: str, generation: int) -> str:
    return f"{CLAIM_PREFIX}/{study}/{generation}"


def is_claim(experiment_name: str) -> bool:
    """A lease claim, not a study: readers listing experiments skip these."""
    return experiment_name.startswith(CLAIM_PREFIX + "/")


def current_holder(client: MlflowClient, study: str, exp_id: str) -> Holder | None:
    """The latest generation's holder (read-only): its heartbeat record on the study, else the
    record its claim was created with (a claimant that died before its first heartbeat)."""
    tags = client.get_experiment(exp_id).tags
    records = {}
    for key, value in tags.items():
        if key.startswith(TAG_PREFIX) and key[len(TAG_PREFIX) :].isdigit():
            holder = Holder.parse(value)
            if holder is not None:
                records[int(key[len(TAG_PREFIX) :])] = holder
    generation = max(records, default=0)
    best = records.get(generation)
    while (claim := client.get_experiment_by_name(claim_name(study, generation + 1))) is not None:
        generation += 1
        best = Holder.parse(claim.tags.get(CLAIM_TAG))
        if best is None:  # not a record this code wrote: held since the claim, a whole ttl
            created = (claim.creation_time or 0) / 1000
            best = Holder(generation, "?", "?", "?", 0, "?", created, created, DEFAULT_TTL_S)
        best = replace(best, generation=generation)
    return best


def study_holder(client: MlflowClient, study: str) -> Holder | None:
    """The holder of a study by name (None: no such experiment, or never driven)."""
    exp = client.get_experiment_by_name(study)
    return None if exp is None else current_holder(client, study, exp.experiment_id)


class StudyLease:
    """This driver's lease on one study: :meth:`acquire`, a heartbeat thread, :meth:`check`
    before every write, :meth:`release`. Use as a context manager."""

    def __init__(
        self,
        client: MlflowClient,
        study: str,
        exp_id: str,
        workdir: Path,
        ttl_s: float | None = None,
    ) -> None:
        self.client, self.study, self.exp_id, self.workdir = client, study, exp_id, workdir
        self.ttl_s = ttl_s or lease_ttl()
        self.holder: Holder | None = None
        self.took_over: Holder | None = None  # the stopped driver this one took over from
        self._last_ok = 0.0  # time.monotonic() before the last renewal that landed
        self._lost: str | None = None
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    # ------------------------------------------------------------------ taking it
    def acquire(self) -> Holder:
        """Claim the next generation, or raise StudyBusyError naming the live holder."""
        for _ in range(_CLAIM_TRIES):
            current = current_holder(self.client, self.study, self.exp_id)
            if current is not None and current.live() and not current.gone_here(self.workdir):
                raise StudyBusyError(
                    f"study {self.study!r} is being run by another driver against this "
                    f"tracking store: {current.describe()}; it can be taken over once its "
                    f"heartbeat is older than its ttl"
                )
            generation = (current.generation if current is not None else 0) + 1
            started = time.monotonic()
            now = time.time()
            me = Holder(
                generation,
                uuid.uuid4().hex,
                socket.gethostname(),
                machine_id(),
                os.getpid(),
                str(self.workdir),
                now,
                now,
                self.ttl_s,
            )
            try:
                claim = self.client.create_experiment(
                    claim_name(self.study, generation), tags={CLAIM_TAG: me.to_json()}
                )
            except MlflowException as e:
                if e.error_code == "RESOURCE_ALREADY_EXISTS":
                    continue  # another driver claimed it first: read who, and refuse
                raise
            self.client.delete_experiment(claim)
            self.holder, self._last_ok = me, started
            self._write(me)
            for key in self.client.get_experiment(self.exp_id).tags:  # older generations
                if key.startswith(TAG_PREFIX) and key != TAG_PREFIX + str(generation):
                    self.client.delete_experiment_tag(self.exp_id, key)
            if current is not None and not current.released:
                self.took_over = current
                log.warning(
                    "took over study %r from a driver that stopped: %s",
                    self.study,
                    current.describe(),
                )
            return me
        raise StudyBusyError(f"study {self.study!r}: other drivers keep claiming it; try again")

    def __enter__(self) -> StudyLease:
        self.acquire()
        self._thread = threading.Thread(target=self._beat, name="study-lease", daemon=True)
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.release()

    # ------------------------------------------------------------------ holding it
    @property
    def limit_s(self) -> float:
        """The age of the last good renewal at which this holder stops writing."""
        return self.ttl_s * (1 - MARGIN_SHARE)

    def check(self) -> None:
        """Raise StudyLeaseLost unless this driver still holds the study."""
        if self._lost is None and time.monotonic() - self._last_ok > self.limit_s:
            self._lose(f"no heartbeat reached the tracking store for over {self.limit_s:g}s")
        if self._lost is not None:
            raise StudyLeaseLost(f"study {self.study!r}: lease lost ({self._lost}); stopped")

    def renew(self) -> None:
        """One heartbeat: re-read the lease (lost if someone holds a newer generation), then
        write this holder's record with a new heartbeat."""
        if self._lost is not None or self.holder is None:
            return
        started = time.monotonic()
        try:
            self.check()
            current = current_holder(self.client, self.study, self.exp_id)
            if current is None or current.id != self.holder.id:
                taker = current.describe() if current is not None else "its record is gone"
                self._lose(f"taken over: {taker}")
                return
            self._write(replace(self.holder, heartbeat=time.time()))
            self._last_ok = started
        except StudyLeaseLost:
            return
        except Exception as e:  # a network error: retried next beat; check() bounds the wait
            log.warning("study %r: lease heartbeat failed: %s", self.study, e)

    def release(self) -> None:
        """Stop the heartbeat; mark the record released (a next driver starts at once)."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=self.ttl_s)
        if self._lost is None and self.holder is not None:
            with contextlib.suppress(Exception):  # unreachable store: the ttl frees it
                self.check()
                self._write(replace(self.holder, heartbeat=time.time(), released=True))
        self._lost = self._lost or "released"

    # ------------------------------------------------------------------ helpers
    def _beat(self) -> None:
        while not self._stop.wait(self.ttl_s / 3):
            self.renew()

    def _write(self, holder: Holder) -> None:
        self.client.set_experiment_tag(
            self.exp_id, TAG_PREFIX + str(holder.generation), holder.to_json()
        )

    def _lose(self, why: str) -> None:
        if self._lost is None:
            self._lost = why
            log.warning(
                "study %r: lease lost (%s); this driver writes nothing more", self.study, why
            )
