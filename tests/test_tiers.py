"""The tier watcher of tests/conftest.py, run on a small suite of its own in a fresh pytest.

A fast test that starts a process, itself or through a thread of its own, fails by name; a
test that starts one it does not declare is warned about; a thread left running by an earlier
test (a heartbeat, a watcher, a thread pool that grows later) starting a process, or starting
a thread that does, is not blamed on the test that happens to run then.
"""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.subprocess

ROOT = Path(__file__).resolve().parents[1]

SUITE = """
import subprocess
import sys
import threading
import time

import pytest

_go = threading.Event()


def _run_python():
    subprocess.run([sys.executable, "-c", "pass"], check=True)


def _later():
    _go.wait(30)
    _run_python()


@pytest.mark.fast
def test_fast_but_starts_a_process():
    _run_python()


def test_starts_an_undeclared_process():
    _run_python()


@pytest.mark.subprocess
def test_leaves_a_thread_behind():
    threading.Thread(target=_later, daemon=True).start()


@pytest.mark.fast
def test_fast_while_an_earlier_thread_starts_a_process():
    _go.set()
    time.sleep(3)


_go_on = threading.Event()


def _spawner():
    _go_on.wait(30)
    threading.Thread(target=_run_python).start()  # as a thread pool growing later does


@pytest.mark.subprocess
def test_leaves_a_spawner_behind():
    threading.Thread(target=_spawner, daemon=True).start()


@pytest.mark.fast
def test_fast_while_an_earlier_thread_starts_a_thread_that_starts_a_process():
    _go_on.set()
    time.sleep(3)


class _Worker(threading.Thread):
    def run(self):
        _run_python()


@pytest.mark.fast
def test_fast_whose_own_thread_starts_a_process():
    worker = _Worker()
    worker.start()
    worker.join()
"""


def test_the_watcher_blames_the_test_that_started_it(tmp_path: Path) -> None:
    shutil.copy(ROOT / "tests" / "conftest.py", tmp_path / "conftest.py")
    (tmp_path / "test_inner.py").write_text(SUITE)
    markers = "\n".join(f"    {m}: x" for m in ("fast", "sim", "ray", "subprocess", "browser",
                                                "s3", "server", "slow"))  # fmt: skip
    (tmp_path / "pytest.ini").write_text(f"[pytest]\nmarkers =\n{markers}\n")
    out = subprocess.run(
        [sys.executable, "-m", "pytest", "-p", "no:cacheprovider", "-rA", "-q", str(tmp_path)],
        cwd=tmp_path, capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    text = out.stdout + out.stderr
    # Judged at teardown (once everything the test started has started): an error there.
    assert "ERROR test_inner.py::test_fast_but_starts_a_process" in text, text
    assert "is in the fast tier but started subprocess" in text
    assert "ERROR test_inner.py::test_fast_whose_own_thread_starts_a_process" in text
    for name in ("test_fast_while_an_earlier_thread_starts_a_process",
                 "test_fast_while_an_earlier_thread_starts_a_thread_that_starts_a_process"):  # fmt: skip
        assert f"ERROR test_inner.py::{name}" not in text, text
    assert "PASSED test_inner.py::test_starts_an_undeclared_process" in text
    assert "started subprocess without declaring it (subprocess at " in text
    assert "test_inner.py:27 test_starts_an_undeclared_process)" in text, text  # where it was
    assert "7 passed, 1 warning, 2 errors" in text, text
