"""The rules behind the store's study lease and the status view, without a store (fast tier).

Who counts as a live holder (heartbeat within its own ttl, not released, not gone from this
machine), when a holder stops itself (its last good renewal ttl - margin ago), how the study's
finish is estimated, and that ``ablate status SPEC --json`` on a fresh work directory shows every
run pending without creating a store.
"""

from __future__ import annotations

import json
import os
import time
from pathlib import Path

import pytest
from typer.testing import CliRunner

from ablate.cli import app
from ablate.tracking.study_lease import Holder, StudyLease, StudyLeaseLost, machine_id
from ablate.tracking.watch import RunView, _study_eta, clock
from tests.ablate.conftest import fake_study

pytestmark = pytest.mark.fast

NOW = 1_000_000.0


def _holder(**changes: object) -> Holder:
    base = dict(generation=3, id="a", host="h", machine=machine_id(), pid=os.getpid(),
                workdir="/elsewhere", since=NOW - 100, heartbeat=NOW - 10, ttl_s=30.0)  # fmt: skip
    return Holder(**(base | changes))  # type: ignore[arg-type]


def test_a_holder_is_live_within_its_own_ttl_until_released() -> None:
    assert _holder().live(NOW)
    assert not _holder(heartbeat=NOW - 31).live(NOW)  # its ttl, not the reader's
    assert _holder(heartbeat=NOW - 31, ttl_s=60.0).live(NOW)
    assert not _holder(released=True).live(NOW)
    record = _holder()
    assert Holder.parse(record.to_json()) == record and Holder.parse("not json") is None
    text = _holder().describe()
    assert f"pid {os.getpid()}" in text and "workdir /elsewhere" in text and "ttl 30s" in text


def test_a_holder_gone_from_this_machine_is_stale_at_once(tmp_path: Path) -> None:
    alive = _holder()
    assert not alive.gone_here(tmp_path)  # this process, another work directory: alive
    assert _holder(workdir=str(tmp_path)).gone_here(tmp_path)  # our work directory's lock
    assert _holder(pid=2**22 + 1).gone_here(tmp_path)  # beyond pid_max: no such process
    assert not _holder(pid=2**22 + 1, machine="another-machine").gone_here(tmp_path)


def test_a_holder_stops_itself_before_its_ttl_runs_out() -> None:
    lease = StudyLease(None, "s", "1", Path("/w"), ttl_s=4.0)  # type: ignore[arg-type]
    lease._last_ok = time.monotonic()
    lease.check()  # just renewed
    lease._last_ok = time.monotonic() - 3.5  # past ttl - 25%: a taker may come soon
    with pytest.raises(StudyLeaseLost, match="no heartbeat reached the tracking store"):
        lease.check()
    with pytest.raises(StudyLeaseLost):  # and stays lost
        lease._last_ok = time.monotonic()
        lease.check()


def _run(status: str, epoch: int | None, eta: float | None, rate: float | None) -> RunView:
    return RunView("v", "a", "t", 0, None, "k", status, epoch=epoch, epochs=4, eta_s=eta,
                   s_per_epoch=rate)  # fmt: skip


def test_the_study_finish_lays_the_remaining_runs_over_the_running_slots() -> None:
    rows = [_run("finished", 4, 0.0, 5.0), _run("running", 2, 10.0, 5.0),
            _run("running", 1, 20.0, None), _run("pending", None, None, None)]  # fmt: skip
    assert _study_eta(rows) == 30.0  # 20 | 10 + 4 x 5 on two slots
    assert _study_eta(rows[:1]) == 0.0
    assert _study_eta([_run("running", None, None, None)]) is None  # nothing timed yet
    assert [clock(s) for s in (None, 5, 65, 7325)] == ["-", "5s", "1m05s", "2h02m"]


def test_status_of_a_study_before_any_store_exists(fake_benchmark, write_yaml, tmp_path) -> None:
    spec = write_yaml("s.yaml", fake_study(name="fresh"))
    wd = tmp_path / "wd"
    result = CliRunner().invoke(app, ["status", str(spec), "--workdir", str(wd), "--json"])
    assert result.exit_code == 0, result.output
    view = json.loads(result.stdout)
    assert view["state"] == "idle" and view["holder"] is None
    assert {r["status"] for r in view["runs"]} == {"pending"} and len(view["runs"]) == 8
    assert (
        not wd.exists()
    )  # reading never creates a work directory or a store (2 variants x 2 tasks x 2 seeds above)
