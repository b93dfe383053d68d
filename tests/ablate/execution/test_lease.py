"""The run lease on object storage (S3 conditional writes, on moto), and a run trained with its
state in S3 that resumes from there after a fault."""

from __future__ import annotations

import time

import pytest

from ablate.execution import worker
from ablate.execution.lease import LeaseLostError, ObjectLease, RunBusyError, hold_run
from ablate.execution.run_state import stored_checkpoint
from ablate.execution.worker import run_one
from ablate.plan.runs import plan
from ablate.spec.loading import load_spec
from ablate.storage import Store
from tests.ablate import faults
from tests.ablate.conftest import tiny_study

pytestmark = [pytest.mark.s3, pytest.mark.sim, pytest.mark.subprocess]


def test_a_live_lease_is_exclusive_and_released(s3_server) -> None:
    url = s3_server.uri("lease-a", "lease.json")
    holder = ObjectLease(url, ttl=2.0)
    holder.acquire(wait_s=1)
    other = ObjectLease(url, ttl=2.0)
    t0 = time.monotonic()
    with pytest.raises(RunBusyError, match="being trained by another process"):
        other.acquire(wait_s=3.0)  # longer than a ttl: renewals keep the lease alive
    assert time.monotonic() - t0 >= 3.0
    holder.check()  # still ours
    holder.release()
    other.acquire(wait_s=1)  # free again at once
    other.release()


def test_a_dead_holder_is_taken_over_after_one_ttl_and_cannot_write(s3_server) -> None:
    url = s3_server.uri("lease-b", "lease.json")
    dead = ObjectLease(url, ttl=1.0)
    dead.acquire(wait_s=1)
    dead._stop.set()  # the holder stalls (a killed node): no more renewals
    dead._thread.join()
    taker = ObjectLease(url, ttl=1.0)
    t0 = time.monotonic()
    taker.acquire(wait_s=10)
    assert time.monotonic() - t0 >= 1.0  # only once the holder was silent for a whole ttl
    with pytest.raises(LeaseLostError):
        dead.check()  # a stale worker learns it before its next checkpoint upload
    taker.check()
    taker.release()


def test_hold_run_on_s3(s3_server, monkeypatch) -> None:
    monkeypatch.setenv("ABLATE_LEASE_TTL_S", "1")
    location = s3_server.uri("lease-c", "runs", "k")
    with hold_run(location) as lease:
        assert Store(location).exists("lease.json")
        with pytest.raises(RunBusyError), hold_run(location, wait_s=1.5):
            pass
        lease.check()
    assert not Store(location).exists("lease.json")


def test_run_state_in_s3_resumes_from_its_last_checkpoint(
    s3_server, write_yaml, workdir, monkeypatch
) -> None:
    """No local run directory at all: the second attempt finds the checkpoint in S3 only."""
    spec = load_spec(write_yaml("s.yaml", tiny_study(seeds=[0])), ["train.epochs=4"])
    run = next(r for r in plan(spec) if r.variant == "ours")
    location = s3_server.uri("study", "runs", run.run_key)
    monkeypatch.setattr(worker, "EPOCH_HOOKS", [faults.hook(faults.Fault(epoch=3))])
    with pytest.raises(RuntimeError, match="fault injected at epoch 3"):
        run_one(run, run_dir=location, cache_dir=workdir.data_dir)
    monkeypatch.setattr(worker, "EPOCH_HOOKS", [])
    store = Store(location)
    assert store.exists(stored_checkpoint(location)) and store.exists("events.jsonl")
    assert not store.exists("lease.json")  # released by the failed attempt
    assert not workdir.run_dir(run.run_key).exists()
    events: list[dict] = []
    result = run_one(run, run_dir=location, cache_dir=workdir.data_dir, emit=events.append)
    assert result.resumed_from_epoch == 2
    named = stored_checkpoint(location)
    assert result.checkpoint.startswith(f"{location}/{named}#sha256=")
    assert named.startswith("ckpt/000004-") and len(store.names("ckpt")) == 2  # two generations
    replayed = [(e["type"], e["step"]) for e in events if e.get("replayed")]
    assert replayed == [("train", 1), ("train", 2), ("eval", 2)]
