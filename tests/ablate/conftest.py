"""Shared fixtures of the orchestration tests (kept minimal: other test files own theirs)."""

from __future__ import annotations

import copy
from pathlib import Path
from typing import Any

import pytest
import yaml

from tests.tiny import PLANNING_POLICY, tiny_policy

FAKE_TASKS = ("reach-v3", "push-v3", "drawer-open-v3")

# A real MetaWorld study small enough for tests: 2 demos of 64-point clouds from a 48x48 ray
# camera, a ~0.1M-parameter policy, 1 evaluation episode of 40 steps.
TINY_STUDY: dict[str, Any] = {
    "name": "tiny",
    "benchmark": {
        "name": "metaworld",
        "options": {
            "n_points": 64,
            "point_cloud": {"width": 48, "height": 48},
            "max_demo_steps": 150,
        },
    },
    "tasks": ["drawer-open-v3"],
    "seeds": [0, 1],
    "policy": tiny_policy({"trend": {"offsets": [2, 4]}}),
    "train": {"epochs": 4, "batch_size": 32, "warmup_steps": 2},
    "data": {"demos": 2},
    # Recording rollouts (on by default) is left to the tests about it: the others stay lean.
    "eval": {
        "every_epochs": 2,
        "episodes": 1,
        "max_steps": 40,
        "n_envs": 1,
        "record": {"episodes": 0},
    },
    "variants": [
        {"name": "dp3", "axis": "guidance", "diff": {"policy": {"trend": {"enabled": False}}}},
        {"name": "ours", "axis": "guidance"},
    ],
}


# The same tiny study on the "fake" benchmark (fixture fake_benchmark): validation and planning
# only, nothing trains.
FAKE_STUDY: dict[str, Any] = {
    "benchmark": {"name": "fake"},
    "tasks": ["reach-v3", "push-v3"],
    "seeds": [0, 1],
    "policy": copy.deepcopy(PLANNING_POLICY),
    "train": {"epochs": 4, "batch_size": 8},
    "data": {"demos": 2},
    "eval": {"every_epochs": 2, "episodes": 1},
    "variants": [
        {"name": "dp3", "axis": "guidance", "diff": {"policy": {"trend": {"enabled": False}}}},
        {"name": "ours", "axis": "guidance"},
    ],
}


def fake_study(**changes: Any) -> dict[str, Any]:
    out = copy.deepcopy(FAKE_STUDY)
    out.update(changes)
    return out


def tiny_study(**changes: Any) -> dict[str, Any]:
    out = copy.deepcopy(TINY_STUDY)
    out.update(changes)
    return out


class _FakeBenchmark:
    """Tasks and dimensions only (no data, no simulator), for validation and planning tests."""

    name = "fake"
    state_dim = 9
    action_dim = 4

    def __init__(self, **options: Any) -> None:
        self.options = options

    def tasks(self) -> list[str]:
        return list(FAKE_TASKS)

    def categories(self) -> dict[str, str]:
        return dict.fromkeys(FAKE_TASKS, "all")

    def dataset_digest(self, tasks: Any, n_demos: int, seed: int) -> str:
        return f"fake-{tasks}-{n_demos}-{seed}-{sorted(self.options.items())}"


@pytest.fixture
def fake_benchmark() -> None:
    """In-process only: registers the "fake" benchmark (Ray workers do not see it)."""
    from core_policy.envs import benchmark_names, register_benchmark

    if "fake" not in benchmark_names():
        register_benchmark("fake", _FakeBenchmark)


@pytest.fixture
def write_yaml(tmp_path: Path):
    """write_yaml("a.yaml", {...} | "text") -> path under tmp_path."""

    def write(name: str, content: dict[str, Any] | str) -> Path:
        path = tmp_path / name
        path.parent.mkdir(parents=True, exist_ok=True)
        text = content if isinstance(content, str) else yaml.safe_dump(content, sort_keys=False)
        path.write_text(text)
        return path

    write.path = lambda name: tmp_path / name  # type: ignore[attr-defined]
    return write


@pytest.fixture(scope="session")
def demo_cache(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """One demo cache for the session: every work directory links its data/ here."""
    return tmp_path_factory.mktemp("demo-cache")


@pytest.fixture
def workdir(tmp_path: Path, demo_cache: Path):
    from ablate.workdir import Workdir

    root = tmp_path / "wd"
    root.mkdir()
    (root / "data").symlink_to(demo_cache, target_is_directory=True)
    return Workdir.resolve(root)


@pytest.fixture(scope="session")
def s3_server():
    """One moto S3 server on loopback for the session (tests/ablate/_s3.py)."""
    from tests.ablate._s3 import moto_s3

    with moto_s3() as s3:
        yield s3
