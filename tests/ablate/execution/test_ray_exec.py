"""ray_exec: a quiet local Ray (the terminal shows ablate's lines, not Ray's)."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import pytest

pytestmark = [pytest.mark.ray, pytest.mark.sim, pytest.mark.subprocess]

ROOT = Path(__file__).resolve().parents[3]


def test_local_ray_is_fresh_and_quiet(tmp_path: Path) -> None:
    """Two things a user must never see:

    - a fresh HOME has no ~/.ray/auth_token: Ray's C++ core generates one and announces it on
      fd 2 before any log level applies; ablate filters that line and keeps every other one;
    - a cluster an earlier `ray start` recorded in <tmp>/ray/ray_current_cluster, now dead:
      a plain ray.init() would try to join it and wait for minutes; ablate starts its own.
    """
    short = Path(tempfile.mkdtemp(prefix="rt", dir="/tmp"))  # Ray's sockets need a short path
    stale = short / "ray"
    stale.mkdir()
    (stale / "ray_current_cluster").write_text("127.0.0.1:1")
    code = (
        "import sys; from ablate.execution.ray_init import init_ray; import ray\n"
        "init_ray(None); ray.shutdown(); print('done')\n"
    )
    env = {**os.environ, "HOME": str(tmp_path), "RAY_USAGE_STATS_ENABLED": "0",
           "RAY_TMPDIR": str(short)}  # fmt: skip
    out = subprocess.run(
        [sys.executable, "-c", code], cwd=ROOT, env=env, capture_output=True, text=True, timeout=90
    )
    shutil.rmtree(short, ignore_errors=True)
    assert out.returncode == 0, out.stderr
    assert (tmp_path / ".ray" / "auth_token").exists()  # the line would have been printed
    assert "authentication token" not in out.stderr + out.stdout
    assert out.stdout.strip() == "done"


def test_launch_order_is_costliest_first_and_stable(write_yaml) -> None:
    from ablate.execution.placement import expected_cost, launch_order
    from ablate.plan.runs import plan
    from ablate.spec.loading import load_spec
    from tests.ablate.conftest import tiny_study

    runs = plan(load_spec(write_yaml("s.yaml", tiny_study())))  # dp3 s0, dp3 s1, ours s0, ours s1
    ordered = [g[0] for g in launch_order([[r] for r in runs])]
    assert [r.variant for r in ordered] == ["ours", "ours", "dp3", "dp3"]  # ours has more params
    assert [r.seed for r in ordered] == [0, 1, 0, 1]  # ties keep plan order
    assert expected_cost(ordered[0]) > expected_cost(ordered[-1])


def test_runs_are_handed_to_ray_only_when_they_can_start() -> None:
    """The driver keeps runs until the study's slots have room, so the costliest waiting run
    takes the next free slot (Ray's queue would start them in its own order)."""
    from ablate.execution.placement import fits

    two_cpus = (2.0, 0.0)
    assert fits((1.0, 0.0), (0.0, 0.0), two_cpus)
    assert fits((1.0, 0.0), (1.0, 0.0), two_cpus)  # a run or a dataset task holds one CPU
    assert not fits((1.0, 0.0), (2.0, 0.0), two_cpus)
    assert not fits((2.0, 0.0), (1.0, 0.0), two_cpus)
    assert fits((4.0, 0.0), (0.0, 0.0), two_cpus)  # nothing held: Ray decides (autoscaling)
    one_gpu = (8.0, 1.0)
    assert fits((1.0, 0.5), (1.0, 0.5), one_gpu)  # two half-GPU runs share the GPU
    assert not fits((1.0, 0.5), (2.0, 1.0), one_gpu)


def test_fractional_gpus_reach_the_ray_request(write_yaml, workdir) -> None:
    """`resources.gpus: 0.5` asks Ray for half a GPU per run, so two runs share one GPU; the
    options are the ones Ray itself accepts (validated by a real remote function, no Ray
    session needed). That Ray then packs two such runs onto one GPU is Ray's, not tested here."""
    import ray

    from ablate.execution.progress import StudyProgress
    from ablate.execution.ray_exec import RayExecutor
    from ablate.execution.remote import execute_remote
    from ablate.execution.run_recorder import RunItem, RunRecorder
    from ablate.plan.runs import plan
    from ablate.spec.loading import load_spec
    from tests.ablate.conftest import tiny_study

    runs = plan(load_spec(write_yaml("g.yaml", tiny_study(resources={"gpus": 0.5}))))
    seen: list[dict] = []
    real = ray.remote(max_retries=0)(execute_remote)

    class _Task:
        def options(self, **kwargs):
            seen.append(kwargs)
            real.options(**kwargs)  # raises on options Ray would refuse
            return self

        def remote(self, *args):
            return "ref"

    recorder = RunRecorder(workdir, None, "0", "0", {}, StudyProgress(0, enabled=False))  # type: ignore[arg-type]
    pool = RayExecutor(workdir, recorder)
    pool.task, pool.sink = _Task(), None
    for run in runs[:2]:
        pool._launch(RunItem([run]))
    assert [(kw["num_gpus"], kw["num_cpus"]) for kw in seen] == [(0.5, 1.0), (0.5, 1.0)]


def test_run_device_from_the_gpu_request(monkeypatch) -> None:
    import pytest
    import torch

    from ablate.execution.worker import run_device

    assert run_device(0) == "cpu"
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    with pytest.raises(RuntimeError, match=r"resources.gpus=0.5 but torch sees no CUDA device"):
        run_device(0.5)
    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)
    assert run_device(0.5) == "cuda" and run_device(2) == "cuda"
