"""`--address`: a real Ray cluster started on loopback (a head and a second node, `ray start`),
joined by the driver; the study finishes with the run keys it has locally."""

from __future__ import annotations

import contextlib
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pytest
from mlflow.tracking import MlflowClient

from ablate import records as R
from ablate.plan.runs import plan
from ablate.spec.loading import load_spec
from tests.ablate.cli.test_cli import _ablate
from tests.ablate.conftest import tiny_study

pytestmark = [pytest.mark.ray, pytest.mark.sim, pytest.mark.subprocess]

RAY = str(Path(sys.executable).with_name("ray"))


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _node(*args: str, tmp: Path) -> subprocess.Popen:
    """`ray start --block`: the node lives exactly as long as this process (its group). Its
    temp dir is the test's own, so the address `ray start` records there dies with the test."""
    env = {**os.environ, "RAY_USAGE_STATS_ENABLED": "0", "RAY_TMPDIR": str(tmp)}
    return subprocess.Popen(
        [RAY, "start", "--block", "--num-cpus", "1", "--disable-usage-stats", *args],
        env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True,
        cwd=tmp,
    )  # fmt: skip


def _stop(proc: subprocess.Popen) -> None:
    with contextlib.suppress(ProcessLookupError):
        os.killpg(proc.pid, signal.SIGTERM)
    with contextlib.suppress(subprocess.TimeoutExpired):
        proc.wait(timeout=30)
    with contextlib.suppress(ProcessLookupError):
        os.killpg(proc.pid, signal.SIGKILL)


def _wait_nodes(address: str, n: int, timeout: float = 120) -> None:
    code = f"import ray; ray.init(address='{address}'); print(len([x for x in ray.nodes() if x['Alive']]))"
    deadline = time.time() + timeout
    while time.time() < deadline:
        out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
        if out.returncode == 0 and out.stdout.strip().endswith(str(n)):
            return
        time.sleep(1)
    raise AssertionError(f"the cluster at {address} did not reach {n} nodes")


@pytest.mark.slow
def test_study_on_a_two_node_loopback_cluster(write_yaml, workdir) -> None:
    tmp_path = Path(tempfile.mkdtemp(prefix="rc", dir="/tmp"))  # Ray's sockets need a short path
    port = _free_port()
    address = f"127.0.0.1:{port}"
    head = _node("--head", "--node-ip-address", "127.0.0.1", "--port", str(port),
                 "--include-dashboard", "false", tmp=tmp_path)  # fmt: skip
    nodes = [head]
    try:
        _wait_nodes(address, 1)
        nodes.append(_node("--address", address, "--node-ip-address", "127.0.0.1", tmp=tmp_path))
        _wait_nodes(address, 2)
        spec_path = write_yaml("c.yaml", tiny_study(name="cluster", seeds=[0]))
        args = ["run", str(spec_path), "--workdir", str(workdir.root), "--address", address]
        driver = _ablate(*args, "--no-progress")
        out = driver.communicate(timeout=420)[0]
        assert driver.returncode == 0, out
        assert "2 trained, 0 cached, 0 failed" in out
    finally:
        for node in reversed(nodes):
            _stop(node)
        shutil.rmtree(tmp_path, ignore_errors=True)
    client = MlflowClient(workdir.tracking_uri)
    exp = client.get_experiment_by_name("cluster")
    children = client.search_runs([exp.experiment_id], f"tags.`{R.TAG_KIND}` = '{R.KIND_RUN}'")
    keys = {c.data.tags[R.TAG_RUN_KEY] for c in children}
    assert keys == {r.run_key for r in plan(load_spec(spec_path))}  # same keys as locally
    assert {c.info.status for c in children} == {"FINISHED"}
