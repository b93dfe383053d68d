"""A two-node Ray cluster on loopback whose worker node cannot see the driver's disk.

The second node runs in its own mount namespace (``unshare --mount``) with an empty tmpfs
over the driver's work directory, and run state lives in S3 (a moto server on loopback), so
the nodes share no path at all. The run's first attempt is pinned to that node (custom
resource ``isolated``, requested for attempt 1 only) and stalls after its epoch-2 checkpoint;
the test kills the node; the retry runs on the head node, resumes from the checkpoint in S3,
and the driver logs the final checkpoint from S3 into MLflow.
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import pytest
from mlflow.tracking import MlflowClient

from ablate import vocab
from ablate.execution import ray_exec
from ablate.execution.run_state import stored_checkpoint
from ablate.execution.scheduler import run_study
from ablate.plan.runs import plan
from ablate.spec.loading import load_spec
from ablate.storage import Store
from ablate.workdir import Workdir
from tests.ablate._cluster import NODE_ENV, reap
from tests.ablate.conftest import tiny_study

RAY = str(Path(sys.executable).with_name("ray"))
ROOT = Path(__file__).resolve().parents[3]
STALL_EPOCH = 3  # the isolated attempt stops after the checkpoint of epoch 3, before its eval
LEASE_TTL_S = "3"


def _unshare_unavailable() -> str | None:
    if sys.platform != "linux" or not hasattr(os, "geteuid") or os.geteuid() != 0:
        return "needs root on Linux (a mount namespace with a tmpfs over the work directory)"
    if shutil.which("unshare") is None:
        return "needs util-linux's `unshare`"
    probe = ["unshare", "--mount", "--propagation", "private", "true"]
    if subprocess.run(probe, capture_output=True).returncode != 0:
        return "`unshare --mount` is not permitted here (a restricted container)"
    return None


pytestmark = [
    pytest.mark.slow,
    pytest.mark.ray,
    pytest.mark.sim,
    pytest.mark.subprocess,
    pytest.mark.s3,
    pytest.mark.skipif(_unshare_unavailable() is not None, reason=str(_unshare_unavailable())),
]


def _free_ports(n: int, lo: int = 42000, hi: int = 42099) -> list[int]:
    """``n`` free loopback ports in a range of their own (never Ray's defaults, so a Ray that
    already runs on this machine is left alone)."""
    ports = []
    for port in range(lo, hi):
        with socket.socket() as s:
            try:
                s.bind(("127.0.0.1", port))
            except OSError:
                continue
        ports.append(port)
        if len(ports) == n:
            return ports
    raise RuntimeError(f"no {n} free ports in {lo}..{hi}")


def _node_ports(ports: list[int], workers: tuple[int, int]) -> list[str]:
    names = ("--node-manager-port", "--object-manager-port", "--dashboard-agent-listen-port",
             "--dashboard-agent-grpc-port", "--metrics-export-port", "--runtime-env-agent-port")  # fmt: skip
    args = [x for name, port in zip(names, ports, strict=True) for x in (name, str(port))]
    return [*args, "--min-worker-port", str(workers[0]), "--max-worker-port", str(workers[1])]


def _start(cmd: list[str], tmp: Path, log: str) -> subprocess.Popen:
    """A node as a process group of its own (killing the group kills the whole node)."""
    env = {**os.environ, **NODE_ENV, "RAY_TMPDIR": str(tmp),
           "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])}  # fmt: skip
    out = (tmp / log).open("w")
    return subprocess.Popen(
        cmd, env=env, stdout=out, stderr=subprocess.STDOUT, start_new_session=True, cwd=tmp
    )


def _kill(proc: subprocess.Popen, sig: int = signal.SIGTERM) -> None:
    with contextlib.suppress(ProcessLookupError):
        os.killpg(proc.pid, sig)
    with contextlib.suppress(subprocess.TimeoutExpired):
        proc.wait(timeout=20)
    with contextlib.suppress(ProcessLookupError):
        os.killpg(proc.pid, signal.SIGKILL)


def _logs(tmp: Path) -> str:
    """The tail of every node's `ray start` output and raylet log (shown when the test fails)."""
    out = []
    for path in [*tmp.glob("*.log"), *tmp.glob("session_*/logs/raylet*.out")]:
        with contextlib.suppress(OSError):
            out.append(f"--- {path}\n" + "\n".join(path.read_text().splitlines()[-15:]))
    return "\n".join(out)


def _alive_nodes() -> int:
    import ray

    return sum(n["Alive"] for n in ray.nodes())


def _join(address: str, env_vars: dict[str, str], timeout: float = 600) -> None:
    """The driver joins the cluster with the stall hook armed in every worker process.

    Called while the head is the only node: both nodes share 127.0.0.1, and a driver that
    attached to the isolated node's raylet would lose its own connection when that node dies.
    """
    import ray

    from ablate.execution.ray_init import RayUnavailableError, init_ray

    # The suite's local Ray (an earlier test's) would make init_ray a no-op, leaving the driver
    # on a one-node Ray that never sees the cluster's second node.
    ray.shutdown()
    runtime_env = {"worker_process_setup_hook": "tests.ablate.execution._stall.install",
                   "env_vars": env_vars}  # fmt: skip
    deadline = time.time() + timeout
    while True:
        try:
            init_ray(address, runtime_env=runtime_env)
            break
        except RayUnavailableError:
            if time.time() > deadline:
                raise
            time.sleep(1)


def _wait_for_nodes(n: int, timeout: float = 600) -> None:
    deadline = time.time() + timeout
    while _alive_nodes() < n:
        assert time.time() < deadline, f"only {_alive_nodes()} of {n} nodes joined"
        time.sleep(0.5)


def _sees_workdir(root: Path) -> list[str]:
    """What a task pinned to the isolated node sees in the driver's work directory."""
    import ray

    probe = ray.remote(num_cpus=0, resources={"isolated": 0.01})(lambda p: sorted(os.listdir(p)))
    return ray.get(probe.remote(str(root)), timeout=120)


def _checkpoint_epoch(store: Store, tmp: Path) -> int | None:
    import torch

    name = stored_checkpoint(store.uri)  # the generation the run's journal names
    if name is None or not store.download(name, tmp / "probe.ckpt"):
        return None
    return int(torch.load(tmp / "probe.ckpt", map_location="cpu", weights_only=True)["epoch"])


def _kill_after_checkpoint(store: Store, node: subprocess.Popen, epoch: int, tmp: Path) -> dict:
    """Watch storage; SIGKILL the node's process group once its checkpoint reaches ``epoch``."""
    seen: dict = {}

    def watch() -> None:
        deadline = time.time() + 240
        while time.time() < deadline:
            with contextlib.suppress(Exception):
                if _checkpoint_epoch(store, tmp) == epoch:
                    journal = (tmp / "journal").with_suffix(".jsonl")
                    store.download("events.jsonl", journal)
                    records = [json.loads(x) for x in journal.open()]
                    seen["journal_steps"] = [r["step"] for r in records if "step" in r]
                    seen["killed_at"] = time.time()
                    _kill(node, signal.SIGKILL)
                    return
            time.sleep(0.3)

    thread = threading.Thread(target=watch, daemon=True)
    thread.start()
    seen["thread"] = thread
    return seen


def test_a_run_survives_losing_a_node_that_shares_no_disk(
    write_yaml, workdir, s3_server, monkeypatch
) -> None:
    import ray
    import torch

    t0 = time.time()
    (workdir.root / "driver-only.txt").write_text("the isolated node must not see this")
    storage = s3_server.uri("cluster-study")
    wd = Workdir.resolve(workdir.root, storage=storage)
    spec_path = write_yaml("c.yaml", tiny_study(
        name="isolated", seeds=[0],
        train={"epochs": 4, "batch_size": 32, "warmup_steps": 2},
        eval={"every_epochs": 1, "episodes": 1, "max_steps": 20, "n_envs": 1},
    ))  # fmt: skip
    spec = load_spec(spec_path)
    (run,) = [r for r in plan(spec) if r.variant == "ours"]  # one run is enough
    store = Store(wd.run_location(run.run_key))

    base = Path("/tmp/ray-storage-test")
    base.mkdir(exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix="c", dir=base))  # Ray's socket paths must stay short
    gcs, dashboard, *ports = _free_ports(14)
    address = f"127.0.0.1:{gcs}"
    common = [RAY, "start", "--block", "--num-cpus", "1", "--node-ip-address", "127.0.0.1",
              "--disable-usage-stats", "--object-store-memory", str(80 * 2**20)]  # fmt: skip
    head = _start([*common, "--head", "--port", str(gcs), "--include-dashboard", "false",
                   "--dashboard-port", str(dashboard),
                   "--temp-dir", str(tmp),
                   *_node_ports(ports[:6], (42100, 42199))], tmp, "head.log")  # fmt: skip
    nodes = [head]
    monkeypatch.setattr(
        ray_exec, "ATTEMPT_HOOKS", [lambda r, n: {"resources": {"isolated": 1}} if n == 1 else {}]
    )
    try:
        env_vars = {**s3_server.env(), "ABLATE_LEASE_TTL_S": LEASE_TTL_S,
                    "ABLATE_TESTS_STALL_EPOCH": str(STALL_EPOCH)}  # fmt: skip
        _join(address, env_vars)  # the driver attaches to the head's raylet (the only node yet)
        # The second node: its own mount namespace, an empty tmpfs over the driver's work dir.
        isolated_cmd = " ".join([*common, "--address", address, "--resources",
                                 "'{\"isolated\": 1}'",
                                 *_node_ports(ports[6:12], (42200, 42299))])  # fmt: skip
        isolated = _start(
            ["unshare", "--mount", "--propagation", "private", "sh", "-c",
             f"mount -t tmpfs tmpfs '{workdir.root}' && exec {isolated_cmd}"],
            tmp, "isolated.log",
        )  # fmt: skip
        nodes.append(isolated)
        _wait_for_nodes(2)
        t_up = time.time()
        assert _sees_workdir(workdir.root) == []  # nothing of the driver's disk, not even data/
        killer = _kill_after_checkpoint(store, isolated, STALL_EPOCH, tmp)
        outcome = run_study(spec, [run], wd, address=address, retries=1)
        killer["thread"].join(timeout=5)
        print(f"cluster up in {t_up - t0:.0f}s, study in {time.time() - t_up:.0f}s")
    except BaseException:
        print(_logs(tmp))
        raise
    finally:
        ray.shutdown()
        for node in reversed(nodes):
            _kill(node)
        reap(tmp)
        shutil.rmtree(tmp, ignore_errors=True)
    assert "killed_at" in killer, "the isolated attempt never reached its checkpoint in S3"
    assert killer["journal_steps"][-1] == STALL_EPOCH  # journal and checkpoint agree
    assert outcome.ok and outcome.count("finished") == 1, [o.detail for o in outcome.outcomes]

    client_ = MlflowClient(wd.tracking_uri)
    (child,) = client_.search_runs(
        [client_.get_experiment_by_name("isolated").experiment_id],
        f"tags.`{vocab.TAG_KIND}` = '{vocab.KIND_RUN}'",
    )
    assert child.info.status == "FINISHED"
    assert child.data.tags[vocab.TAG_ATTEMPTS] == "2"
    assert child.data.tags[vocab.TAG_RESUMED_FROM] == str(STALL_EPOCH)  # the resumed epoch
    assert [m.step for m in client_.get_metric_history(child.info.run_id, "loss")] == [1, 2, 3, 4]
    # The checkpoint artifact came from S3: no run state was ever written to the driver's disk.
    assert not wd.run_dir(run.run_key).exists()
    local = client_.download_artifacts(
        child.info.run_id, f"{vocab.ARTIFACT_CHECKPOINT_DIR}/latest.ckpt", str(workdir.root)
    )
    assert torch.load(local, map_location="cpu", weights_only=True)["epoch"] == 4
    assert not store.exists("lease.json")  # released by the attempt that finished
    phases = {k: round(v, 1) for k, v in child.data.metrics.items() if k.startswith("time/")}
    print(f"resumed attempt's phases (s): {phases}")
