"""A MetaWorld episode's initial state is a function of (task, seed) alone, in any process.

The env is built once and re-seeded per episode (core_policy/envs/metaworld.py), so the test runs
two fresh interpreters that visit the seeds in different orders, with steps in between, and
compares the first frames bit for bit.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

pytestmark = [pytest.mark.sim, pytest.mark.subprocess]

ROOT = Path(__file__).resolve().parents[2]
TASK = "pick-place-v3"  # its reset_model rejects invalid layouts (a while loop over draws)

_SCRIPT = """
import hashlib, json, sys
import numpy as np
from core_policy.envs.camera import PointCloudConfig
from core_policy.envs.metaworld import MetaWorldEnv

env = MetaWorldEnv(sys.argv[1], PointCloudConfig(width=32, height=32, n_points=32))
out = []
for seed in json.loads(sys.argv[2]):
    f = env.reset(seed)
    digest = hashlib.sha256(
        f.raw.tobytes() + f.point_cloud.tobytes() + f.state.tobytes() + f.ee_pose.tobytes()
    ).hexdigest()
    out.append([seed, digest, f.raw[:7].tolist()])
    for _ in range(5):  # leave the simulator somewhere else before the next reset
        env.step(np.array([0.5, -0.5, 0.5, 1.0], dtype=np.float32))
env.close()
print(json.dumps(out))
"""


def _first_frames(seeds: list[int]) -> list[tuple[int, str, list[float]]]:
    done = subprocess.run(
        [sys.executable, "-c", _SCRIPT, TASK, json.dumps(seeds)],
        capture_output=True,
        text=True,
        check=True,
        cwd=ROOT,
        env={**os.environ, "PYTHONPATH": str(ROOT)},
        timeout=300,
    )
    return [tuple(row) for row in json.loads(done.stdout.strip().splitlines()[-1])]


def test_same_seed_same_first_frame_across_processes_and_histories() -> None:
    a = _first_frames([3, 4, 3])
    b = _first_frames([4, 3])
    by_seed_a = {seed: digest for seed, digest, _ in a}
    assert a[0][1] == a[2][1]  # seed 3 again after seed 4 and steps: identical
    assert {seed: digest for seed, digest, _ in b} == by_seed_a  # another process, other order
    assert by_seed_a[3] != by_seed_a[4]  # different seeds differ ...
    obj3, obj4 = np.array(a[0][2][4:7]), np.array(a[1][2][4:7])
    assert np.linalg.norm(obj3 - obj4) > 1e-3  # ... in where the object starts


def test_one_goal_build_gives_the_episodes_of_mt1s_fifty(monkeypatch: pytest.MonkeyPatch) -> None:
    """The env is built as MT1 with one goal (cheaper: no 49 goal-sampling resets); every
    episode is the one MT1's default 50 goals give, frame for frame, and MetaWorld's goal count
    is left as it was for anyone else in the process."""
    import gymnasium
    import metaworld

    from core_policy.envs.camera import PointCloudConfig
    from core_policy.envs.metaworld import MetaWorldEnv

    cfg = PointCloudConfig(width=32, height=32, n_points=32)
    fast = MetaWorldEnv(TASK, cfg)
    fast.reset(0)
    assert metaworld._N_GOALS == 50
    make = gymnasium.make

    def fifty_goals(*args, **kwargs):
        assert kwargs.pop("num_goals") == 1
        return make(*args, **kwargs)

    monkeypatch.setattr(gymnasium, "make", fifty_goals)
    default = MetaWorldEnv(TASK, cfg)
    default.reset(0)
    monkeypatch.undo()
    for seed in (0, 3, 11):
        frames = [env.reset(seed) for env in (fast, default)]
        for _ in range(4):  # and the dynamics after it
            frames += [env.step(np.array([0.5, -0.5, 0.5, 1.0], dtype=np.float32))[0]
                       for env in (fast, default)]  # fmt: skip
        for a, b in zip(frames[::2], frames[1::2], strict=True):
            for field in ("raw", "point_cloud", "state", "ee_pose"):
                np.testing.assert_array_equal(getattr(a, field), getattr(b, field))
    for env in (fast, default):
        env.close()
