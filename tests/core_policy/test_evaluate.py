"""Receding-horizon evaluation: protocol on a fake env, experts and batching on real MetaWorld."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from core_policy.config import EvalConfig
from core_policy.envs import get_benchmark
from core_policy.envs.camera import PointCloudConfig
from core_policy.envs.metaworld import ExpertPolicy, MetaWorldEnv
from core_policy.evaluate import (
    EPISODE_KEY,
    RAW_OBS_KEY,
    EpisodeRecord,
    Evaluator,
    Frame,
    evaluate,
    rollout,
    success_rate,
    torch_policy_fn,
)

pytestmark = [pytest.mark.sim]

torch.set_num_threads(1)


class CountingEnv:
    """Instant fake: state = [seed, steps], success once steps reach 3 + seed % 5 (seeds 4, 9.. never)."""

    def reset(self, seed: int) -> Frame:
        self.seed, self.t = seed, 0
        return self._frame()

    def step(self, action: np.ndarray) -> tuple[Frame, bool]:
        assert action.shape == (2,)
        self.t += 1
        return self._frame(), self.seed % 5 != 4 and self.t >= 3 + self.seed % 5

    def close(self) -> None:
        pass

    def _frame(self) -> Frame:
        s = np.array([self.seed, self.t], np.float32)
        return Frame(np.full((4, 3), self.t, np.float32), s, np.zeros((2, 4), np.float32), s * 1.0)


class LazyCountingEnv(CountingEnv):
    """CountingEnv that skips frames it is told nobody will see, and remembers which it drew."""

    def reset(self, seed: int) -> Frame:
        self.rendered: list[int] = [0]
        return super().reset(seed)

    def step(self, action: np.ndarray, observe: bool = True) -> tuple[Frame, bool]:
        frame, success = super().step(action)
        if observe:
            self.rendered.append(self.t)
            return frame, success
        return Frame(None, frame.state, frame.ee_pose, frame.raw), success


def test_only_frames_of_the_next_window_are_rendered() -> None:
    """With n_a = 4 and n_obs = 2, the policy's windows hold steps 3, 4 of each chunk: the env is
    asked to render only those (and the reset frame); the policy sees the same observations."""
    kw = {"task": "t", "n_obs": 2, "episodes": 1, "seed": 4, "max_steps": 12}
    eager_calls, eager = _record_calls(n_a=4)
    lazy_calls, lazy = _record_calls(n_a=4)
    envs: list[LazyCountingEnv] = []

    def make() -> LazyCountingEnv:
        envs.append(LazyCountingEnv())
        return envs[-1]

    assert rollout(CountingEnv, eager, **kw) == rollout(make, lazy, **kw)
    for a, b in zip(eager_calls, lazy_calls, strict=True):
        np.testing.assert_array_equal(a["point_cloud"], b["point_cloud"])
    # seed 4 never succeeds: 12 steps in chunks of 4 -> rendered steps 3, 4, 7, 8, 11, 12
    assert envs[0].rendered == [0, 3, 4, 7, 8, 11, 12]


def _record_calls(n_a: int) -> tuple[list[dict[str, np.ndarray]], object]:
    calls: list[dict[str, np.ndarray]] = []

    def policy(obs: dict[str, np.ndarray]) -> np.ndarray:
        calls.append(obs)
        return np.zeros((len(obs["state"]), n_a, 2), np.float32)

    return calls, policy


def test_history_padding_task_id_and_no_raw_obs() -> None:
    calls, policy = _record_calls(n_a=2)
    rollout(CountingEnv, policy, task="t", n_obs=3, episodes=1, seed=0, max_steps=4, task_id=7)
    first, second = calls[0], calls[1]
    assert first["point_cloud"].shape == (1, 3, 4, 3) and first["state"].shape == (1, 3, 2)
    np.testing.assert_array_equal(first["state"][0, :, 1], [0, 0, 0])  # first frame repeated
    np.testing.assert_array_equal(second["state"][0, :, 1], [0, 1, 2])  # then the last 3 frames
    np.testing.assert_array_equal(first["task_id"], [7])
    assert first["task_id"].dtype == np.int64 and first["point_cloud"].dtype == np.float32
    assert RAW_OBS_KEY not in first


def test_batched_equals_sequential_with_refill() -> None:
    kw = {"task": "t", "n_obs": 2, "episodes": 7, "seed": 10, "max_steps": 8}
    _, policy = _record_calls(n_a=3)
    seq = rollout(CountingEnv, policy, n_envs=1, **kw)
    for n_envs in (2, 3, 16):
        assert rollout(CountingEnv, policy, n_envs=n_envs, **kw) == seq
    assert [r.seed for r in seq] == list(range(10, 17))
    assert seq[0] == EpisodeRecord("t", 10, True, 3, 3)
    assert seq[4] == EpisodeRecord("t", 14, False, 8, None)  # never succeeds: runs max_steps
    assert success_rate(seq) == pytest.approx(6 / 7)


def test_bad_policy_output_is_reported() -> None:
    with pytest.raises(ValueError, match=r"policy must return \(B=1, n_a>=1, A\)"):
        rollout(CountingEnv, lambda o: np.zeros((1, 2)), task="t", n_obs=1, episodes=1, seed=0,
                max_steps=3)  # fmt: skip


@pytest.fixture(scope="module")
def bench():  # type: ignore[no-untyped-def]
    return get_benchmark("metaworld", point_cloud={"width": 32, "height": 32, "n_points": 32})


def _expert_by_hand(task: str, seed: int, max_steps: int) -> int | None:
    """Ground truth: the scripted expert in a plain loop on a fresh env per episode."""
    env = MetaWorldEnv(task, PointCloudConfig(width=32, height=32, n_points=32))
    frame = env.reset(seed)
    expert = ExpertPolicy(task)
    for step in range(1, max_steps + 1):
        frame, success = env.step(expert.act(frame.raw))
        if success:
            env.close()
            return step
    env.close()
    return None


def test_expert_through_evaluator_matches_expert(bench) -> None:  # type: ignore[no-untyped-def]
    task = "handle-press-v3"
    cfg = EvalConfig(episodes=3, seed=500, max_steps=150, n_envs=3)
    records = evaluate(bench.make_evaluator(task), ExpertPolicy(task), cfg)
    truth = [_expert_by_hand(task, 500 + i, 150) for i in range(3)]
    assert [r.first_success_step for r in records] == truth
    assert success_rate(records) == 1.0


def test_batched_equals_sequential_on_metaworld(bench) -> None:  # type: ignore[no-untyped-def]
    """A fixed torch policy (hand to the cloud centroid closes drawers): B=1 vs B=2, refill.

    Only per-sample reductions and elementwise ops, so the output of a sample does not depend on
    the batch it is in: results must be identical, not just close.
    """

    class Fixed(torch.nn.Module):
        def __init__(self) -> None:
            super().__init__()
            self.gain = torch.nn.Parameter(torch.tensor(8.0))

        def predict_action(self, obs, generator=None, noise=None):  # type: ignore[no-untyped-def]
            target = obs["point_cloud"][:, -1].mean(dim=1)  # (B, 3)
            move = torch.tanh(self.gain * (target - obs["state"][:, -1, :3]))  # (B, 3)
            grip = torch.tanh(obs["state"][:, -2, 2:3] - 0.1)  # (B, 1), uses the history
            step = torch.cat([move, grip], dim=1)  # (B, 4)
            return torch.stack([step * (1 - 0.1 * k) for k in range(4)], dim=1)  # (B, 4, 4)

    fn = torch_policy_fn(Fixed())
    evaluator: Evaluator = bench.make_evaluator("drawer-close-v3")
    runs = {
        n_envs: evaluator.evaluate(
            fn, n_obs=2, cfg=EvalConfig(episodes=3, seed=0, max_steps=30, n_envs=n_envs)
        )
        for n_envs in (1, 2)
    }
    assert runs[1] == runs[2]
    assert [r.seed for r in runs[1]] == [0, 1, 2]

    class Eager(MetaWorldEnv):
        def step(self, action: np.ndarray) -> tuple[Frame, bool]:  # type: ignore[override]
            return super().step(action)  # renders every frame

    cloud = PointCloudConfig(width=32, height=32, n_points=32)
    eager = Evaluator("drawer-close-v3", lambda: Eager("drawer-close-v3", cloud))
    cfg = EvalConfig(episodes=3, seed=0, max_steps=30, n_envs=2)
    assert eager.evaluate(fn, n_obs=2, cfg=cfg) == runs[2]  # skipping unseen frames changes nothing
    eager.close()
    assert any(r.success and r.steps % 4 for r in runs[1])  # stopped mid-chunk, slot refilled


def test_diffusion_noise_is_per_episode_so_batching_cannot_change_actions() -> None:
    """A real (untrained, stochastic) MTG policy: a row's actions do not depend on its batch."""
    from core_policy.variants import preset

    cfg = preset("cpu_small", {"unet": {"down_dims": [16, 32]}, "n_points": 16})
    from core_policy.policy import MTGPolicy

    policy = MTGPolicy(cfg).eval()
    fn = torch_policy_fn(policy, generator_seed=5)
    rng = np.random.default_rng(0)
    obs = {
        "point_cloud": rng.normal(size=(3, 3, 16, 3)).astype(np.float32),
        "state": rng.normal(size=(3, 3, 9)).astype(np.float32),
        EPISODE_KEY: np.array([[100, 0], [101, 6], [102, 12]], dtype=np.int64),
    }
    batched = fn(obs)
    for i in range(3):
        alone = fn({k: v[i : i + 1] for k, v in obs.items()})
        # Float32 GEMMs of another batch size round differently (ulps, more with a thread
        # count an earlier test set); shared noise would differ by tenths.
        np.testing.assert_allclose(alone[0], batched[i], rtol=1e-4, atol=1e-5)
    other_step = dict(obs, **{EPISODE_KEY: obs[EPISODE_KEY] + [0, 6]})
    assert not np.allclose(fn(other_step), batched)  # a new replanning step draws new noise
