"""Rollout recording (core_policy.record) on real MetaWorld with MuJoCo's offscreen renderer:
the same episodes, actions and outcomes with recording on and off; files that decode to
frames; and a clean skip, said once, where an env cannot render."""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
import pytest

from core_policy.config import EvalConfig
from core_policy.evaluate import Evaluator, Frame, evaluate
from core_policy.record import FRAME_SIZE, EpisodeRecorder
from tests._video import decode_video

pytestmark = [pytest.mark.sim]

TASK = "drawer-open-v3"


def _benchmark():  # type: ignore[no-untyped-def]
    from core_policy.envs.metaworld import MetaWorldBenchmark

    return MetaWorldBenchmark(n_points=64, point_cloud={"width": 48, "height": 48})


class _Logged:
    """A deterministic PolicyFn that keeps every observation it was given."""

    def __init__(self) -> None:
        self.seen: list[dict[str, np.ndarray]] = []

    def __call__(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        self.seen.append({k: v.copy() for k, v in obs.items()})
        state = obs["state"][:, -1]  # (B, 9): move away from the hand, gripper closing
        act = np.concatenate([np.tanh(-state[:, :3]), np.ones((len(state), 1))], axis=1)
        return np.repeat(act[:, None, :].astype(np.float32), 4, axis=1)  # (B, 4, 4)


def test_recording_changes_no_outcome_and_writes_decodable_media(tmp_path: Path) -> None:
    evaluator = _benchmark().make_evaluator(TASK)  # its env replays any seed from its reset
    cfg = EvalConfig(episodes=2, seed=100_000, max_steps=24, n_envs=1)
    plain, watched = _Logged(), _Logged()
    off = evaluate(evaluator, plain, cfg, n_obs=2)
    tape = EpisodeRecorder(TASK, 1, tmp_path, prefix="e1-")
    on = evaluate(evaluator, watched, cfg, n_obs=2, observer=tape)
    evaluator.close()
    assert on == off  # same episodes, same outcomes
    assert len(plain.seen) == len(watched.seen)
    for a, b in zip(plain.seen, watched.seen, strict=True):  # same observations, so same actions
        assert a.keys() == b.keys() and all(np.array_equal(a[k], b[k]) for k in a)
    videos = sorted(p for p in tape.written if not p.endswith(".png"))
    assert videos == [f"{TASK}/e1-seed100000.mp4"]  # the first episode only
    frames = decode_video(tmp_path / videos[0])
    assert len(frames) >= 24 // 4 and frames[0].shape == (FRAME_SIZE, FRAME_SIZE, 3)
    assert frames[0].std() > 5  # a picture of the scene, not a blank frame
    from PIL import Image

    cloud = np.asarray(Image.open(tmp_path / f"{TASK}/e1-seed100000_cloud.png"))
    assert cloud.ndim == 3 and cloud.shape[1] > cloud.shape[0]  # a row of views


class _NoRender:
    """An EpisodeEnv without render_rgb: recording must skip it, never fail."""

    def reset(self, seed: int) -> Frame:
        return self._frame()

    def step(self, action: np.ndarray) -> tuple[Frame, bool]:
        return self._frame(), False

    def close(self) -> None:
        pass

    def _frame(self) -> Frame:
        return Frame(
            np.zeros((8, 3), np.float32), np.zeros(2, np.float32), np.zeros((2, 4)), np.zeros(1)
        )


class _BrokenRender(_NoRender):
    def render_rgb(self, width: int, height: int) -> np.ndarray:
        from core_policy.envs.render import RenderUnavailable

        raise RenderUnavailable("no EGL on this test machine")


@pytest.mark.parametrize("env_type", [_NoRender, _BrokenRender])
def test_no_renderer_is_said_once_and_skipped(tmp_path: Path, env_type: type) -> None:
    from core_policy import record

    record._warned.clear()
    cfg = EvalConfig(episodes=2, seed=0, max_steps=5, n_envs=1)
    policy = lambda obs: np.zeros((len(obs["state"]), 1, 2), np.float32)  # noqa: E731
    plain = evaluate(Evaluator("t", env_type), policy, cfg, n_obs=1)
    tape = EpisodeRecorder("t", 2, tmp_path)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        for _ in range(2):
            assert evaluate(Evaluator("t", env_type), policy, cfg, n_obs=1, observer=tape) == plain
    said = [w for w in caught if "rollout recording skipped" in str(w.message)]
    assert len(said) == 1 and tape.written == [] and not any(tmp_path.iterdir())
