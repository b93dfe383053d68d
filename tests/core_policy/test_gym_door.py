"""The gymnasium door (core_policy.envs.gym_door): MetaWorld's episode env as a gymnasium.Env
passing gymnasium's own env checker, and a registered classic-control env (continuous
MountainCar) with a synthetic point-cloud function as the built-in `gym` benchmark: checked,
its expert's demos built, a tiny policy trained one epoch and evaluated one episode."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from core_policy.config import EvalConfig, TrainConfig
from core_policy.envs import as_gym, get_benchmark
from core_policy.evaluate import evaluate
from tests.core_policy.conftest import tiny_config

pytestmark = [pytest.mark.sim]

CAR = "MountainCarContinuous-v0"


def car_cloud(env: object, obs: np.ndarray) -> np.ndarray:
    """32 points: the hill's profile and a small cluster where the car is (synthetic)."""
    track = np.linspace(-1.2, 0.6, 24)
    hill = np.stack([track, 0.45 * np.sin(3 * track), np.zeros_like(track)], axis=1)
    x = float(obs[0])
    ring = np.linspace(0, 2 * np.pi, 8, endpoint=False)
    car = np.stack(
        [x + 0.05 * np.cos(ring), 0.45 * np.sin(3 * x) + 0.05 * np.sin(ring), 0.05 + 0 * ring],
        axis=1,
    )
    return np.concatenate([hill, car]).astype(np.float32)  # (32, 3)


def pump(raw: np.ndarray) -> np.ndarray:
    """Scripted expert: push along the velocity (from rest, push left), which climbs out."""
    velocity = raw[1]
    return np.array([1.0 if velocity > 0 else -1.0], dtype=np.float32)


@pytest.fixture(scope="module")
def car():  # type: ignore[no-untyped-def]
    return get_benchmark(
        "gym", env_id=CAR, point_cloud=f"{__name__}:car_cloud", expert=f"{__name__}:pump",
        max_demo_steps=400,
    )  # fmt: skip


def test_metaworld_as_gym_passes_the_env_checker() -> None:
    env = as_gym("metaworld", "drawer-open-v3", seed=100_000, n_points=64,
                 point_cloud={"width": 48, "height": 48})  # fmt: skip
    assert env.observation_space["point_cloud"].shape == (64, 3)
    assert env.observation_space["state"].shape == (9,)
    assert env.action_space.shape == (4,) and env.action_space.high.max() == 1.0
    obs, info = env.reset()
    assert info == {"episode_seed": 100_000} and env.reset()[1] == {"episode_seed": 100_001}
    again, _ = env.reset(seed=100_000)  # a seed names an episode: the same first frame
    assert all(np.array_equal(obs[k], again[k]) for k in obs)
    check_env(env, skip_render_check=True)


def test_a_registered_gymnasium_env_plugs_in_trains_and_evaluates(car, tmp_path: Path) -> None:
    from core_policy.train import train

    assert car.tasks() == [CAR] and (car.state_dim, car.action_dim) == (2, 1)
    env = as_gym(car, CAR, seed=3, max_steps=50)
    assert env.observation_space["point_cloud"].shape == (32, 3)
    check_env(env, skip_render_check=True)
    data = car.make_dataset(CAR, 2, 0, tmp_path, progress=False)
    assert car.dataset_digest(CAR, 2, 0) == data.digest
    policy_cfg = tiny_config({"state_dim": 2, "action_dim": 1})
    result = train(policy_cfg, TrainConfig(epochs=1, batch_size=32, warmup_steps=1), data.path)
    cfg = EvalConfig(episodes=1, seed=100_000, max_steps=24, n_envs=1)
    (record,) = evaluate(car.make_evaluator(CAR), result.policy, cfg)
    assert record.task == CAR and record.seed == 100_000 and 1 <= record.steps <= 24


def test_a_bad_point_cloud_function_is_a_clear_error() -> None:
    with pytest.raises(ValueError, match="point_cloud='no_such_module:f': cannot import"):
        get_benchmark("gym", env_id=CAR, point_cloud="no_such_module:f")
    with pytest.raises(ValueError, match="not a registered gymnasium id"):
        get_benchmark("gym", env_id="Nope-v9", point_cloud=f"{__name__}:car_cloud")
