"""Test tiers by the real components a test starts, checked while the tests run.

Every test module declares the heavy components its tests start (``pytestmark``): ``sim``
(MuJoCo / MetaWorld environments), ``ray`` (a Ray instance), ``subprocess`` (another Python
or CLI process), ``browser`` (Chromium), ``s3`` (moto's S3 server), ``server`` (an
``mlflow server``). ``fast`` marks the one-minute tier (``python -m pytest -m fast``).

The markers are checked while the tests run: this file watches the entry points of those
components (``ray.init``, ``ray.get``, ``gymnasium.make``, ``subprocess.Popen``, moto's
server), fails a ``fast`` test that starts any, and warns (by name, in pytest's summary) about
a test that starts one it does not declare. Ray is one
instance for the whole suite (``ray_cluster``), started on first use, with the test-only
fault hook installed in its workers.
"""

from __future__ import annotations

import functools
import os
import subprocess
import threading
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest

HEAVY = ("sim", "ray", "subprocess", "browser", "s3", "server")
_touched: dict[str, str] = {}  # component -> where the current test first started it
_depth = {"ray.init": 0}
# Which test each Python thread works for: the test that was running when the main thread
# started it, or whatever test its starting thread works for. A thread an earlier test left
# behind (a lease heartbeat, a progress watcher, a thread pool that grows later) starts
# things that are not the current test's doing.
_test = {"id": 0}
_works_for: dict[int, int] = {}


def _current_owner() -> int | None:
    if threading.current_thread() is threading.main_thread():
        return _test["id"]
    return _works_for.get(threading.get_ident())


def _record(component: str) -> None:
    if _current_owner() == _test["id"] and component not in _touched:
        _touched[component] = _caller()


def _caller() -> str:
    """The innermost frames outside this file: where a warning sends the reader."""
    import traceback

    here = Path(__file__).name
    frames = [f for f in traceback.extract_stack(limit=12) if Path(f.filename).name != here]
    return " <- ".join(f"{Path(f.filename).name}:{f.lineno} {f.name}" for f in frames[::-1][:3])


def _watch_threads() -> None:
    """Tag each thread with its owner when it starts; ``_bootstrap_inner`` (CPython) runs in
    the new thread before its ``run``, also for subclasses that override ``run``."""
    bootstrap = threading.Thread._bootstrap_inner  # type: ignore[attr-defined]
    if getattr(bootstrap, "_ablate_watched", False):
        return
    original_start = threading.Thread.start

    def start(self: threading.Thread) -> None:
        self._ablate_owner = _current_owner()  # type: ignore[attr-defined]
        return original_start(self)

    def bootstrap_inner(self: threading.Thread) -> None:
        _works_for[threading.get_ident()] = getattr(self, "_ablate_owner", None)
        try:
            return bootstrap(self)
        finally:
            _works_for.pop(threading.get_ident(), None)

    bootstrap_inner._ablate_watched = True  # type: ignore[attr-defined]
    threading.Thread.start = start  # type: ignore[method-assign]
    threading.Thread._bootstrap_inner = bootstrap_inner  # type: ignore[attr-defined]


def _wrap(owner: object, name: str, component: str | Callable[..., str | None]) -> None:
    original = getattr(owner, name)
    if getattr(original, "_ablate_watched", False):
        return

    @functools.wraps(original)
    def watched(*args, **kwargs):
        which = component(*args, **kwargs) if callable(component) else component
        if which:
            _record(which)
        if name == "init":
            _depth["ray.init"] += 1
            try:
                return original(*args, **kwargs)
            finally:
                _depth["ray.init"] -= 1
        return original(*args, **kwargs)

    watched._ablate_watched = True  # type: ignore[attr-defined]
    setattr(owner, name, watched)


def _popen_component(self, args, *rest, **kwargs) -> str | None:
    """What a new process is: nothing for git and Ray's own daemons (counted as ``ray``)."""
    if _depth["ray.init"] or _from_glfw():
        return None
    argv = [args] if isinstance(args, str | os.PathLike) else list(args)
    text = " ".join(str(a) for a in argv)
    head = Path(str(argv[0])).name if argv else ""
    if head in ("git", "uname"):  # version probes (MLflow's first import runs `uname -p`)
        return None
    if "mlflow" in text and " server" in text:
        _record("server")
    if "chrom" in text or "playwright" in text:
        return "browser"
    return "subprocess"


def _from_glfw() -> bool:
    """glfw (imported with MuJoCo's viewer) probes its library in a child Python once: not a
    process the test starts."""
    import traceback

    return any("glfw" in frame.filename for frame in traceback.extract_stack(limit=40))


def _install_watchers() -> None:
    import gymnasium
    import ray

    # Not ``ray.remote``: Ray's own modules decorate with it at import time, which starts
    # nothing (a call that does start Ray goes through ``ray.init``, or waits in get/wait).
    for name in ("init", "get", "wait"):
        _wrap(ray, name, "ray")
    _wrap(gymnasium, "make", lambda *a, **k: "sim")
    _wrap(subprocess.Popen, "__init__", _popen_component)
    try:
        from moto.server import ThreadedMotoServer
    except ImportError:  # s3 tests skip themselves without moto
        return
    _wrap(ThreadedMotoServer, "start", "s3")


def pytest_configure(config: pytest.Config) -> None:
    _watch_threads()
    _install_watchers()


@pytest.hookimpl(wrapper=True)
def pytest_runtest_protocol(item: pytest.Item, nextitem: pytest.Item | None) -> Iterator[None]:
    _touched.clear()
    _test["id"] += 1
    return (yield)


RECORD = os.environ.get("ABLATE_TEST_TIERS_RECORD")  # a path: record, do not enforce
_recorded: dict[str, dict] = {}


@pytest.hookimpl(wrapper=True)
def pytest_runtest_makereport(item: pytest.Item, call: pytest.CallInfo):
    report = yield
    if RECORD:
        entry = _recorded.setdefault(item.nodeid, {"seconds": 0.0, "components": []})
        entry["seconds"] += report.duration
        entry["components"] = sorted(_touched)
        return report
    if call.when != "teardown" or not report.passed:
        return report
    declared = {m.name for m in item.iter_markers() if m.name in (*HEAVY, "fast")}
    if "fast" in declared and _touched:  # the fast tier's promise: it fails the test
        report.outcome = "failed"
        report.longrepr = (
            f"{item.nodeid} is in the fast tier but started {', '.join(sorted(_touched))} "
            f"({_where(_touched)}): take it out of the fast tier and mark it "
            f"pytest.mark.{sorted(_touched)[0]}"
        )
    elif undeclared := sorted(set(_touched) - declared):  # a marker to add: said, not failed
        item.warn(
            pytest.PytestWarning(
                f"started {', '.join(undeclared)} without declaring it "
                f"({_where({c: _touched[c] for c in undeclared})}): add "
                f"pytest.mark.{undeclared[0]} to the test or its module"
            )
        )
    return report


def _where(components: dict[str, str]) -> str:
    return "; ".join(f"{c} at {where}" for c, where in sorted(components.items()))


# ----------------------------------------------------------------------------- one Ray


@pytest.fixture(scope="session")
def fault_armory(tmp_path_factory: pytest.TempPathFactory):
    """The file the suite's Ray workers read armed faults from (tests/ablate/faults.py)."""
    from tests.ablate import faults

    armory = faults.Armory(tmp_path_factory.mktemp("faults") / "faults.txt")
    armory.disarm()
    return armory


@pytest.fixture(scope="session")
def _ray_cleanup():
    yield
    import ray

    ray.shutdown()


@pytest.fixture
def ray_cluster(fault_armory, _ray_cleanup):
    """The suite's one local Ray (tests/ablate/_ray.py), with the fault hook in every worker
    process; yields the fault armory, disarmed again after the test."""
    from tests.ablate._ray import ensure_ray

    ensure_ray(fault_armory.path)
    yield fault_armory
    fault_armory.disarm()


@pytest.fixture
def ray_address(ray_cluster) -> str:
    """The suite's Ray as a cluster address: a subprocess driver given ``--address`` joins it
    (as a team's driver joins its cluster) instead of starting a Ray of its own."""
    import ray

    return ray.get_runtime_context().gcs_address
