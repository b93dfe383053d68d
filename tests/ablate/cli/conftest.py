"""A finished tiny study whose run recorded a rollout video, shared by the `ablate eval`,
rollouts report and MLflow-UI video tests (trained once per session, through the suite's Ray)."""

from __future__ import annotations

import copy
from pathlib import Path

import pytest
import yaml

from tests.ablate.conftest import tiny_study

RECORDED_TASK = "drawer-open-v3"


def recorded_spec() -> dict:
    """One variant, one seed, two epochs evaluated once (the last) with 1 episode recorded."""
    spec = tiny_study(
        name="recstudy", seeds=[0], variants=[{"name": "ours", "axis": "guidance"}],
        baseline="ours", method="ours",
    )  # fmt: skip
    spec["train"] = {**copy.deepcopy(spec["train"]), "epochs": 2}
    spec["eval"] = {**copy.deepcopy(spec["eval"]), "record": {"episodes": 1}}
    return spec


@pytest.fixture(scope="session")
def recorded_study(tmp_path_factory: pytest.TempPathFactory, fault_armory, demo_cache: Path):
    """(work directory, spec path) of the finished study."""
    from ablate.execution.scheduler import run_study
    from ablate.plan.runs import plan
    from ablate.spec.loading import load_spec
    from ablate.workdir import Workdir
    from tests.ablate._ray import ensure_ray

    root = tmp_path_factory.mktemp("recorded") / "wd"
    root.mkdir()
    (root / "data").symlink_to(demo_cache, target_is_directory=True)
    spec_path = root.parent / "recstudy.yaml"
    spec_path.write_text(yaml.safe_dump(recorded_spec(), sort_keys=False))
    spec = load_spec(spec_path)
    wd = Workdir.resolve(root)
    ensure_ray(fault_armory.path)
    assert run_study(spec, plan(spec), wd, max_parallel=1).ok
    return wd, spec_path
