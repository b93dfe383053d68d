"""Ray-cast point clouds: geometry of the rays, FPS/padding, and real MetaWorld frames."""

from __future__ import annotations

import numpy as np
import pytest
from pydantic import ValidationError

from core_policy.envs.camera import PointCloudConfig, farthest_point_sample, ray_directions
from core_policy.envs.metaworld import MetaWorldEnv

pytestmark = [pytest.mark.sim]

SMALL = PointCloudConfig(width=64, height=64, n_points=256)


def test_central_ray_points_at_look_at() -> None:
    cfg = PointCloudConfig(width=9, height=9)
    dirs = ray_directions(cfg).reshape(9, 9, 3)
    want = np.subtract(cfg.look_at, cfg.position)
    want /= np.linalg.norm(want)
    np.testing.assert_allclose(dirs[4, 4], want, atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(dirs, axis=-1), 1.0)
    assert dirs[0, 4, 2] > dirs[8, 4, 2]  # image row 0 looks higher than the last row


def test_config_rejects_bad_crop_and_unknown_keys() -> None:
    with pytest.raises(ValidationError, match="crop_min"):
        PointCloudConfig(crop_min=(0, 0, 0), crop_max=(1, 1, 0))
    with pytest.raises(ValidationError):
        PointCloudConfig(resolution=84)  # type: ignore[call-arg]


def test_fps_exact_count_deterministic_and_padding() -> None:
    rng = np.random.default_rng(0)
    pts = rng.uniform(-1, 1, size=(1000, 3))
    a = farthest_point_sample(pts, 64)
    assert a.shape == (64, 3)
    np.testing.assert_array_equal(a, farthest_point_sample(pts, 64))
    assert len(np.unique(a, axis=0)) == 64
    assert farthest_point_sample(pts[:20], 8, tree_height=7).shape == (8, 3)  # small input
    few = pts[:5]
    padded = farthest_point_sample(few, 12)
    assert padded.shape == (12, 3)
    np.testing.assert_array_equal(padded[:5], few)  # cyclic repeat keeps only real points
    assert {tuple(p) for p in padded} == {tuple(p) for p in few}


@pytest.fixture(scope="module")
def pick_place_frames() -> list:
    env = MetaWorldEnv("pick-place-v3", SMALL)
    frames = [env.reset(seed) for seed in (0, 1)]
    frame = frames[-1]
    for _ in range(5):
        frame, _ = env.step(np.array([0.0, 0.0, -1.0, 1.0], np.float32))
    frames.append(frame)
    env.close()
    return frames


def test_cloud_shape_crop_and_object_present(pick_place_frames: list) -> None:
    lo, hi = np.array(SMALL.crop_min), np.array(SMALL.crop_max)
    for f in pick_place_frames:
        assert f.point_cloud.shape == (SMALL.n_points, 3) and f.point_cloud.dtype == np.float32
        assert np.all(f.point_cloud >= lo - 1e-6) and np.all(f.point_cloud <= hi + 1e-6)
        puck = f.raw[4:7]  # object position from the simulator
        near = np.linalg.norm(f.point_cloud - puck, axis=1) < 0.04
        assert near.sum() >= 5, "the puck must be visible in the cloud"
        assert np.all(f.point_cloud[:, 2] > -0.02), "table surface hits must be gone"


def test_state_and_ee_pose_layout(pick_place_frames: list) -> None:
    f = pick_place_frames[-1]
    assert f.state.shape == (9,) and f.ee_pose.shape == (2, 4)
    np.testing.assert_array_equal(f.ee_pose[0], f.ee_pose[1])  # single arm: both slots equal
    tcp = (f.state[3:6] + f.state[6:9]) / 2  # centre of the two finger sites
    np.testing.assert_allclose(f.ee_pose[0, :3], tcp, atol=1e-5)
    assert f.ee_pose[0, 3] == pytest.approx(f.raw[3])  # gripper opening
    np.testing.assert_allclose(f.state[:3], f.raw[:3], atol=1e-5)  # hand position


def test_same_seed_same_cloud(pick_place_frames: list) -> None:
    env = MetaWorldEnv("pick-place-v3", SMALL)
    again = env.reset(1)
    env.close()
    np.testing.assert_array_equal(again.point_cloud, pick_place_frames[1].point_cloud)
    assert not np.array_equal(pick_place_frames[0].raw, pick_place_frames[1].raw)
