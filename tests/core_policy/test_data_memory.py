"""Paper-scale memory: streamed checksums and normalizer limits, memory-mapped replay arrays.

The arrays here are small, but span several streaming blocks (frame_blocks reads 1,000 frames at
a time), so the block-by-block paths are the ones exercised.
"""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np
import pytest
import zarr

from core_policy.data import ReplayBuffer, WindowSampler, write_replay_buffer
from core_policy.envs.replay_zarr import array_checksum, invalid_reason, open_arrays
from core_policy.normalizer import LimitsNormalizer

FRAMES = 2_600  # three streaming blocks, the last one partial


def _episodes(rng: np.random.Generator, n: int = 4) -> list[dict[str, np.ndarray]]:
    lengths = np.full(n, FRAMES // n)
    lengths[-1] += FRAMES - lengths.sum()
    return [
        {
            "point_cloud": rng.normal(size=(t, 16, 3)).astype(np.float32) * (i + 1),
            "state": rng.normal(size=(t, 5)).astype(np.float32),
            "action": rng.uniform(-3, 7, size=(t, 4)).astype(np.float32),
            "ee_pose": rng.normal(size=(t, 2, 4)).astype(np.float32),
        }
        for i, t in enumerate(lengths)
    ]


@pytest.fixture(scope="module")
def dataset(tmp_path_factory: pytest.TempPathFactory) -> Path:
    rng = np.random.default_rng(0)
    path = tmp_path_factory.mktemp("mem") / "buf.zarr"
    return write_replay_buffer(path, _episodes(rng), [0, 1, 0, 1], {"tasks": ["a", "b"]})


def test_streamed_checksum_equals_the_whole_array_digest(dataset: Path) -> None:
    lazy = open_arrays(dataset)["data/point_cloud"]
    assert isinstance(lazy, zarr.Array)  # not read into memory
    whole = np.asarray(lazy[...])
    expected = hashlib.sha256(np.ascontiguousarray(whole).tobytes()).hexdigest()
    assert array_checksum(lazy) == array_checksum(whole) == expected


def test_streamed_limits_equal_the_float64_fit(dataset: Path) -> None:
    buf = ReplayBuffer.load(dataset)
    channels = {"action": 4, "state": 5, "point_cloud": 3}
    data = {"action": buf.action, "state": buf.state, "point_cloud": buf.point_cloud}
    fitted = LimitsNormalizer(channels).fit(data)
    lazy = open_arrays(dataset)
    from_zarr = LimitsNormalizer(channels).fit({k: lazy[f"data/{k}"] for k in channels})
    for key, arr in data.items():
        x = arr.astype(np.float64).reshape(-1, arr.shape[-1])  # the former whole-array fit
        lo, hi = x.min(axis=0), x.max(axis=0)
        scale = 2.0 / (hi - lo)
        for norm in (fitted, from_zarr):
            np.testing.assert_array_equal(
                getattr(norm, f"{key}_scale").numpy(), scale.astype(np.float32)
            )
            np.testing.assert_array_equal(
                getattr(norm, f"{key}_offset").numpy(), (-1.0 - lo * scale).astype(np.float32)
            )


def test_large_arrays_are_memory_mapped_and_batch_identically(dataset: Path) -> None:
    in_ram = ReplayBuffer.load(dataset)
    mapped = ReplayBuffer.load(dataset, mmap_above_bytes=100_000)  # point_cloud is 499 KB
    assert isinstance(mapped.point_cloud.base, np.memmap)  # a view of the map, not a copy
    assert not mapped.point_cloud.flags.writeable
    assert not isinstance(mapped.action.base, np.memmap)  # small arrays stay in memory
    np.testing.assert_array_equal(mapped.point_cloud, in_ram.point_cloud)

    cached = list((dataset.parent / f"{dataset.name}.mmap").glob("data-point_cloud-*.npy"))
    assert len(cached) == 1
    stamp = cached[0].stat().st_mtime_ns
    ReplayBuffer.load(dataset, mmap_above_bytes=100_000)
    assert cached[0].stat().st_mtime_ns == stamp  # decompressed once, then reused

    rows = np.random.default_rng(1).permutation(1_300)[:64]  # 2,600 frames at stride 2
    a = WindowSampler(in_ram, 3, 8, 6, [5, 10], anchor_stride=2).batch(rows)
    b = WindowSampler(mapped, 3, 8, 6, [5, 10], anchor_stride=2).batch(rows)
    for key in ("point_cloud", "state", "task_id"):
        assert a["obs"][key].equal(b["obs"][key])
    assert a["action"].equal(b["action"]) and a["future"].equal(b["future"])


def test_a_truncated_map_is_rebuilt(dataset: Path) -> None:
    ReplayBuffer.load(dataset, mmap_above_bytes=100_000)
    (cached,) = (dataset.parent / f"{dataset.name}.mmap").glob("data-point_cloud-*.npy")
    cached.write_bytes(cached.read_bytes()[:1000])  # a crash mid-copy cannot do this (rename),
    mapped = ReplayBuffer.load(dataset, mmap_above_bytes=100_000)  # but a full disk might
    np.testing.assert_array_equal(mapped.point_cloud, ReplayBuffer.load(dataset).point_cloud)


def test_damaged_chunk_is_still_detected_by_the_streamed_check(tmp_path: Path) -> None:
    rng = np.random.default_rng(2)
    path = write_replay_buffer(tmp_path / "d.zarr", _episodes(rng, 2), [0, 0], {"tasks": ["a"]})
    digest = zarr.open_group(str(path), mode="r").attrs["digest"]
    assert invalid_reason(path, digest) is None
    chunk = next(p for p in (path / "data" / "state" / "c").rglob("*") if p.is_file())
    chunk.write_bytes(chunk.read_bytes()[::-1])
    assert invalid_reason(path, digest) is not None
