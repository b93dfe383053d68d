"""A study on a benchmark that only an installed plugin provides, through the command line.

The point_reach example (tests/plugins/point_reach) is pip-installed into a --target site that
the driver sees on PYTHONPATH; local Ray workers inherit that environment (ray_init keeps the
driver's PYTHONPATH), so they find the same entry point and simulator.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
from mlflow.tracking import MlflowClient

from ablate import vocab
from tests.ablate.conftest import tiny_study
from tests.plugins import POINT_REACH, ROOT, env_with, install, write_plugin

pytestmark = [pytest.mark.ray, pytest.mark.sim, pytest.mark.subprocess]


def ablate(*args: str, sites: list[Path], timeout: float) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "ablate.cli", *args], cwd=ROOT, env=env_with(*sites),
        capture_output=True, text=True, timeout=timeout,
    )  # fmt: skip


def point_reach_study() -> dict:
    raw = tiny_study(name="reach", seeds=[0], tasks=["reach-near"])
    raw["benchmark"] = {"name": "point_reach", "options": {"n_points": 32, "max_demo_steps": 30}}
    raw["data"] = {"demos": 4}
    raw["eval"] = {"every_epochs": 2, "episodes": 2, "max_steps": 20, "n_envs": 2}
    return raw


@pytest.mark.slow
def test_a_study_runs_on_an_installed_benchmark_plugin(write_yaml, tmp_path: Path) -> None:
    site = install(tmp_path / "site", POINT_REACH)
    spec = write_yaml("reach.yaml", point_reach_study())
    wd = tmp_path / "wd"

    plan = ablate("plan", str(spec), "--workdir", str(wd), sites=[site], timeout=120)
    assert plan.returncode == 0, plan.stdout + plan.stderr
    assert "reach-near" in plan.stdout and "pending" in plan.stdout

    run = ablate(
        "run", str(spec), "--workdir", str(wd), "--max-parallel", "2", "--no-progress",
        sites=[site], timeout=600,
    )  # fmt: skip
    assert run.returncode == 0, run.stdout + run.stderr
    assert "2 trained, 0 cached, 0 failed" in run.stdout + run.stderr

    client = MlflowClient(f"sqlite:///{wd / 'mlflow.db'}")
    exp = client.get_experiment_by_name("reach")
    children = client.search_runs(
        [exp.experiment_id], f"tags.`{vocab.TAG_KIND}` = '{vocab.KIND_RUN}'"
    )
    assert sorted(c.data.tags[vocab.TAG_VARIANT] for c in children) == ["dp3", "ours"]
    for child in children:
        assert child.info.status == "FINISHED"
        success = client.get_metric_history(child.info.run_id, "eval/success/reach-near")
        assert sorted(m.step for m in success) == [2, 4]  # closed-loop rollouts in the plugin
        assert all(0.0 <= m.value <= 1.0 for m in success)


def test_spec_names_a_broken_plugin_exit_2_with_its_import_error(write_yaml, tmp_path) -> None:
    broken = write_plugin(
        tmp_path, "broken-sim", {"broken_sim": "broken_sim:Bench"}, "import no_such_simulator\n"
    )
    site = install(tmp_path / "site", broken)
    raw = point_reach_study()
    raw["benchmark"] = {"name": "broken_sim"}
    spec = write_yaml("broken.yaml", raw)
    out = ablate("plan", str(spec), "--workdir", str(tmp_path / "wd"), sites=[site], timeout=120)
    assert out.returncode == 2, out.stdout + out.stderr
    assert "broken.yaml" in out.stderr and "benchmark.name" in out.stderr
    assert "broken-sim 0.0.1" in out.stderr and "no_such_simulator" in out.stderr
    assert "Traceback" not in out.stderr
    # a name no installed package declares lists the plugins that are there
    raw["benchmark"] = {"name": "point_reach"}
    out = ablate(
        "plan",
        str(write_yaml("b2.yaml", raw)),
        "--workdir",
        str(tmp_path / "wd"),
        sites=[site],
        timeout=120,
    )
    assert out.returncode == 2 and "broken_sim" in out.stderr and "metaworld" in out.stderr
