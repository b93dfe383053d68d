"""Benchmarks from the "ablate.benchmarks" entry-point group, with real installed metadata.

Each check runs in a fresh interpreter whose PYTHONPATH holds a pip --target site: discovery is
per process and cached, and a site on sys.path is exactly how an installed plugin is seen.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from tests.plugins import POINT_REACH, ROOT, env_with, install, write_plugin

pytestmark = [pytest.mark.sim, pytest.mark.subprocess]


def probe(code: str, *sites: Path) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-c", code], cwd=ROOT, env=env_with(*sites), capture_output=True,
        text=True, timeout=120,
    )  # fmt: skip


@pytest.fixture(scope="module")
def sites(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """Three installs: the point_reach example, a broken plugin, and two clashing ones."""
    tmp = tmp_path_factory.mktemp("plugins")
    broken = write_plugin(
        tmp, "broken-sim", {"broken_sim": "broken_sim:Bench"}, "import no_such_simulator\n"
    )
    clash_plugin = write_plugin(
        tmp, "other-lab", {"point_reach": "other_lab:Bench"}, "class Bench: ...\n"
    )
    clash_builtin = write_plugin(
        tmp, "mw-fork", {"metaworld": "mw_fork:Bench"}, "class Bench: ...\n"
    )
    return {
        "ok": install(tmp / "ok", POINT_REACH),
        "broken": install(tmp / "broken", broken),
        "other": install(tmp / "other", clash_plugin),
        "fork": install(tmp / "fork", clash_builtin),
    }


def test_plugin_is_listed_without_importing_it_and_loads_on_use(sites) -> None:
    code = (
        "import json, sys\n"
        "from core_policy.envs import benchmark_names, benchmark_source, get_benchmark\n"
        "names = benchmark_names()\n"
        "before = 'point_reach' in sys.modules\n"
        "b = get_benchmark('point_reach', n_points=32)\n"
        "print(json.dumps({'names': names, 'before': before, 'after': 'point_reach' in\n"
        "  sys.modules, 'source': benchmark_source('point_reach'), 'tasks': b.tasks(),\n"
        "  'dims': [b.state_dim, b.action_dim], 'mujoco': 'mujoco' in sys.modules}))\n"
    )
    out = probe(code, sites["ok"])
    assert out.returncode == 0, out.stderr
    got = json.loads(out.stdout)
    # the built-ins come without a reinstall (fallback table or ablate's own entry points)
    assert {"metaworld", "zarr", "point_reach"} <= set(got["names"])
    assert got["before"] is False and got["after"] is True
    assert (
        "point-reach 0.1.0" in got["source"] and "point_reach:PointReachBenchmark" in got["source"]
    )
    assert got["tasks"] == ["reach-near", "reach-far"] and got["dims"] == [3, 2]
    assert got["mujoco"] is False  # listing and building a plugin imports no other simulator


def test_same_seed_same_episode_and_the_expert_solves_it(sites, tmp_path: Path) -> None:
    code = (
        "import numpy as np, sys\n"
        "from point_reach import PointReachBenchmark, PointReachEnv, expert\n"
        "env = PointReachEnv('reach-far', 32)\n"
        "a, b = env.reset(7), env.reset(7)\n"
        "assert np.array_equal(a.point_cloud, b.point_cloud) and a.point_cloud.shape == (32, 3)\n"
        "assert not np.array_equal(env.reset(8).state, a.state)\n"
        "f = env.reset(7)\n"
        "for step in range(1, 30):\n"
        "    f, solved = env.step(expert(f.raw))\n"
        "    if solved: break\n"
        "assert solved and f.ee_pose.shape == (2, 4), step\n"
        "bench = PointReachBenchmark(n_points=32)\n"
        f"ref = bench.make_dataset(['reach-near', 'reach-far'], 2, 0, {str(tmp_path)!r}, False)\n"
        "assert ref.digest == bench.dataset_digest(['reach-near', 'reach-far'], 2, 0)\n"
        "assert ref.digest != bench.dataset_digest(['reach-near', 'reach-far'], 2, 1)\n"
        "from core_policy.envs.replay_zarr import open_arrays\n"
        "arr = open_arrays(ref.path)\n"
        "print(arr['meta/episode_task'].tolist(), arr['data/point_cloud'].shape[1:])\n"
    )
    out = probe(code, sites["ok"])
    assert out.returncode == 0, out.stderr
    assert out.stdout.split("]")[0] == "[0, 0, 1, 1" and "(32, 3)" in out.stdout


def test_a_broken_plugin_names_itself_its_entry_point_and_the_import_error(sites) -> None:
    code = (
        "from core_policy.envs import BenchmarkPluginError, benchmark_names, get_benchmark\n"
        "assert 'broken_sim' in benchmark_names()  # listing never imports it\n"
        "try:\n"
        "    get_benchmark('broken_sim')\n"
        "except BenchmarkPluginError as e:\n"
        "    print(e)\n"
    )
    out = probe(code, sites["broken"])
    assert out.returncode == 0, out.stderr
    msg = out.stdout
    assert "benchmark 'broken_sim'" in msg and "broken_sim = broken_sim:Bench" in msg
    assert "broken-sim 0.0.1" in msg and "ModuleNotFoundError" in msg
    assert "no_such_simulator" in msg and "Traceback" not in msg


@pytest.mark.parametrize(
    ("clashing", "first", "second"),
    [
        ("other", "point-reach 0.1.0", "other-lab 0.0.1"),  # two plugins
        ("fork", "built-in", "mw-fork 0.0.1"),  # a plugin and a built-in
    ],
)
def test_two_sources_of_one_name_is_a_clear_error(sites, clashing, first, second) -> None:
    code = (
        "from core_policy.envs import BenchmarkPluginError, benchmark_names\n"
        "try:\n"
        "    benchmark_names()\n"
        "except BenchmarkPluginError as e:\n"
        "    print(e)\n"
    )
    out = probe(code, sites["ok"], sites[clashing])
    assert out.returncode == 0, out.stderr
    assert "declared twice" in out.stdout, out.stdout
    assert first in out.stdout and second in out.stdout


def test_register_benchmark_still_works_and_refuses_an_installed_name(sites) -> None:
    code = (
        "from core_policy.envs import benchmark_names, get_benchmark, register_benchmark\n"
        "from point_reach import PointReachBenchmark\n"
        "register_benchmark('mine', PointReachBenchmark)\n"
        "assert 'mine' in benchmark_names() and get_benchmark('mine').n_points == 64\n"
        "try:\n"
        "    register_benchmark('point_reach', PointReachBenchmark)\n"
        "except ValueError as e:\n"
        "    print(e)\n"
    )
    out = probe(code, sites["ok"])
    assert out.returncode == 0, out.stderr
    assert "already registered" in out.stdout and "point-reach 0.1.0" in out.stdout
