from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import zarr

from core_policy.data import ReplayBuffer, WindowSampler, clipped_fraction, write_replay_buffer

pytestmark = pytest.mark.fast


def _episode(length: int, start: float) -> dict[str, np.ndarray]:
    frames = np.arange(length, dtype=np.float32) + start  # frame value = global index
    return {
        "point_cloud": np.repeat(frames[:, None, None], 3, axis=2).repeat(4, axis=1),
        "state": np.repeat(frames[:, None], 2, axis=1),
        "action": np.repeat(frames[:, None], 3, axis=1),
        "ee_pose": np.repeat(frames[:, None, None], 4, axis=2).repeat(2, axis=1),
    }


@pytest.fixture
def buffer(tmp_path: Path) -> ReplayBuffer:
    path = write_replay_buffer(
        tmp_path / "b.zarr", [_episode(10, 0), _episode(12, 10)], [0, 1], {"tasks": ["a", "b"]}
    )
    return ReplayBuffer.load(path)


def test_round_trip(buffer: ReplayBuffer) -> None:
    assert buffer.episode_ends.tolist() == [10, 22]
    assert buffer.tasks == ["a", "b"]
    assert buffer.point_cloud.shape == (22, 4, 3)


def test_window_padding_at_both_ends(buffer: ReplayBuffer) -> None:
    sampler = WindowSampler(buffer, n_obs=3, horizon=8, n_action=6, offsets=[5])
    first = sampler.frame_idx[0]
    assert first.tolist() == [0, 0, 0, 1, 2, 3, 4, 5]  # pad_before = n_obs - 1 repeats frame 0
    ep0 = sampler.frame_idx[sampler.frame_idx.max(axis=1) < 10]
    assert ep0[-1].tolist() == [7, 8, 9, 9, 9, 9, 9, 9]  # current frame = last; pad_after
    # every frame of the episode is the current frame (index n_obs-1) of exactly one window
    assert sorted(ep0[:, 2].tolist()) == list(range(10))
    ep1 = sampler.frame_idx[sampler.frame_idx.min(axis=1) >= 10]
    assert ep1.min() == 10 and ep1.max() == 21  # windows never cross episodes


def test_future_targets_clip_to_episode_end(buffer: ReplayBuffer) -> None:
    sampler = WindowSampler(buffer, n_obs=3, horizon=8, n_action=6, offsets=[2, 5, 20])
    batch = sampler.batch(np.arange(len(sampler)))
    current = batch["obs"]["state"][:, -1, 0].numpy()  # frame value of the current frame
    future = batch["future"][:, :, 0, 0].numpy()  # (W, K)
    end = np.where(current < 10, 9, 21)
    for k, off in enumerate([2, 5, 20]):
        np.testing.assert_array_equal(future[:, k], np.minimum(current + off, end))
    assert batch["future"].shape == (len(sampler), 3, 2, 4)
    assert batch["obs"]["task_id"].tolist() == [0] * 10 + [1] * 12


def test_anchor_stride_keeps_every_kth_window(buffer: ReplayBuffer) -> None:
    full = WindowSampler(buffer, 3, 8, 6, [5])
    strided = WindowSampler(buffer, 3, 8, 6, [5], anchor_stride=4)
    assert len(strided) == 3 + 3  # ceil(10/4) + ceil(12/4)
    assert (strided.frame_idx[:, 1:] - strided.frame_idx[:, :-1] <= 1).all()  # contiguous
    assert set(map(tuple, strided.frame_idx)) <= set(map(tuple, full.frame_idx))


def test_inconsistent_buffer_is_rejected(tmp_path: Path) -> None:
    ep = _episode(5, 0)
    ep["state"] = ep["state"][:4]
    with pytest.raises(ValueError, match="episode state has 4 frames"):
        write_replay_buffer(tmp_path / "bad.zarr", [ep])
    # a buffer edited after writing is caught when loaded, naming the file and the array
    path = write_replay_buffer(tmp_path / "ok.zarr", [_episode(5, 0)])
    root = zarr.open_group(str(path), mode="a")
    root["data"].create_array("state", data=np.zeros((4, 2), np.float32), overwrite=True)
    with pytest.raises(ValueError, match=r"ok\.zarr: data/state has 4 frames"):
        ReplayBuffer.load(path)


def test_clipped_fraction_counts_targets_past_the_episode_end() -> None:
    # n_obs 1, horizon 1, n_action 1: one window per frame, t = 0..9 for a 10-frame episode.
    assert clipped_fraction([10], 1, 1, 1, [1]) == pytest.approx(1 / 10)  # only t = 9
    assert clipped_fraction([10], 1, 1, 1, [5]) == pytest.approx(5 / 10)  # t = 5..9
    assert clipped_fraction([10], 1, 1, 1, [1, 5]) == pytest.approx(6 / 20)
    assert clipped_fraction([10, 20], 1, 1, 1, [5]) == pytest.approx((5 + 5) / 30)
    assert clipped_fraction([10], 1, 1, 1, [20]) == 1.0
    # stride 2 keeps t = 0, 2, 4, 6, 8: t >= 5 clipped for offset 5
    assert clipped_fraction([10], 1, 1, 1, [5], anchor_stride=2) == pytest.approx(2 / 5)


def test_clipped_fraction_agrees_with_the_sampler(buffer: ReplayBuffer) -> None:
    offsets = [2, 4, 9]
    sampler = WindowSampler(buffer, n_obs=3, horizon=8, n_action=6, offsets=offsets)
    last = np.repeat(buffer.episode_ends - 1, [10, 12])  # each frame's episode's last frame
    at_end = sampler.future_idx == last[sampler.frame_idx[:, 2]][:, None]
    cur = sampler.frame_idx[:, 2:3]
    clipped = at_end & (cur + np.array(offsets) > last[cur])  # landed on the end by clipping
    lengths = [10, 12]
    assert clipped_fraction(lengths, 3, 8, 6, offsets) == pytest.approx(clipped.mean())
