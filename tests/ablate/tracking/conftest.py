"""The tracking tests' study: a two-variant spec on the fake benchmark, begun in a fresh store."""

from __future__ import annotations

from pathlib import Path

import pytest

from ablate.plan.runs import plan
from ablate.spec.loading import load_spec
from ablate.tracking.tracker import Tracker
from ablate.workdir import Workdir
from tests.tiny import PLANNING_POLICY

SPEC = {
    "name": "study-a",
    "benchmark": {"name": "fake"},
    "tasks": ["reach-v3"],
    "seeds": [0],
    "policy": PLANNING_POLICY,
    "train": {"epochs": 2},
    "eval": {"every_epochs": 1, "episodes": 2},
    "variants": [
        {"name": "dp3", "diff": {"policy": {"trend": {"enabled": False}}}},
        {"name": "ours"},
    ],
}


@pytest.fixture
def tracked_study(fake_benchmark, write_yaml, tmp_path: Path):
    spec = load_spec(write_yaml("a.yaml", SPEC))
    tracker = Tracker(Workdir.resolve(tmp_path / "wd"))
    exp_id, parent_id = tracker.begin_study(spec)
    return spec, plan(spec), tracker, exp_id, parent_id
