"""Memory-map caches that cannot be poisoned or fill the disk (issue 23, item 6).

The map of a replay array lives in the work directory's demo cache, or beside a dataset in a
directory only this user can write, else in the per-user 0700 cache: never in a shared
temporary directory. It is filled from bytes checked against the dataset's own checksum, a
failed fill leaves no temporary file, and `stale_maps` finds what a rebuilt dataset left.
"""

from __future__ import annotations

import stat
from pathlib import Path

import numpy as np
import pytest
import zarr

from core_policy.data import ReplayBuffer
from core_policy.envs import get_benchmark
from core_policy.envs import replay_mmap as rm
from core_policy.envs.replay_zarr import Episode, write_replay

pytestmark = pytest.mark.fast
SMALL = 1_000  # bytes: point clouds above this are mapped


def _write(path: Path, value: float = 1.0, episodes: int = 2) -> Path:
    rng = np.random.default_rng(int(value))
    eps = [
        Episode(
            point_cloud=rng.normal(size=(12, 16, 3)).astype(np.float32) + value,
            state=np.full((12, 4), value, np.float32),
            action=np.full((12, 2), value, np.float32),
            ee_pose=np.zeros((12, 2, 4), np.float32),
            task_index=0,
        )
        for _ in range(episodes)
    ]
    write_replay(path, eps, ["t"], {"digest": f"made-{value}"})
    return path


@pytest.fixture(autouse=True)
def user_cache(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    monkeypatch.setenv("CORE_POLICY_CACHE_DIR", str(tmp_path / "user-cache"))
    return tmp_path / "user-cache"


def _mode(path: Path) -> int:
    return stat.S_IMODE(path.stat().st_mode)


def _maps(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.iterdir() if not p.name.endswith(".lock"))


def test_a_dataset_used_in_place_maps_into_the_demo_cache(tmp_path: Path) -> None:
    shared = tmp_path / "shared"
    shared.mkdir()
    source = _write(shared / "robotwin.zarr")
    shared.chmod(0o777)  # a directory others may write: nothing of ours is trusted in it
    ref = get_benchmark("zarr", path=source).make_dataset(["t"], 2, 0, tmp_path / "wd" / "data")
    assert ref.path == source
    mapped = ReplayBuffer.load(ref.path, mmap_above_bytes=SMALL)
    assert isinstance(mapped.point_cloud.base, np.memmap)
    folder = tmp_path / "wd" / "data" / "robotwin.zarr.mmap"
    assert _mode(folder) == 0o700
    assert [n for n in _maps(folder) if n.endswith(".npy")]  # point_cloud mapped there
    assert not (shared / "robotwin.zarr.mmap").exists()
    np.testing.assert_array_equal(mapped.point_cloud, ReplayBuffer.load(source).point_cloud)


def test_a_shared_directory_without_a_demo_cache_maps_into_the_private_user_cache(
    tmp_path: Path, user_cache: Path
) -> None:
    shared = tmp_path / "shared"
    shared.mkdir()
    source = _write(shared / "d.zarr")
    shared.chmod(0o777)
    ReplayBuffer.load(source, mmap_above_bytes=SMALL)
    assert not (shared / "d.zarr.mmap").exists()
    folder = user_cache / "mmap" / "d.zarr.mmap"
    assert _mode(user_cache / "mmap") == 0o700 and _mode(folder) == 0o700
    assert any(n.endswith(".npy") for n in _maps(folder))
    assert rm.map_dir(source) == folder


def test_a_planted_map_without_its_record_is_refilled(tmp_path: Path) -> None:
    source = _write(tmp_path / "d.zarr")
    real = ReplayBuffer.load(source).point_cloud
    ReplayBuffer.load(source, mmap_above_bytes=SMALL)
    (npy,) = rm.map_dir(source).glob("data-point_cloud-*.npy")
    np.save(npy, np.zeros_like(real))  # same name, shape and dtype, other bytes, no record
    npy.with_name(npy.name + ".json").unlink()
    np.testing.assert_array_equal(
        ReplayBuffer.load(source, mmap_above_bytes=SMALL).point_cloud, real
    )


def test_a_fill_that_fails_midway_leaves_no_temporary_file(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    source = _write(tmp_path / "d.zarr", episodes=3)

    def interrupted(arr, frames: int = 1_000):  # type: ignore[no-untyped-def]
        yield np.asarray(arr[:5])
        raise KeyboardInterrupt  # Ctrl-C (or any error) after the first block was written

    monkeypatch.setattr(rm, "frame_blocks", interrupted)
    with pytest.raises(KeyboardInterrupt):
        ReplayBuffer.load(source, mmap_above_bytes=SMALL)
    folder = rm.map_dir(source)
    assert not [n for n in _maps(folder) if ".tmp-" in n or n.endswith(".npy")]
    monkeypatch.undo()
    np.testing.assert_array_equal(
        ReplayBuffer.load(source, mmap_above_bytes=SMALL).point_cloud,
        ReplayBuffer.load(source).point_cloud,
    )


def test_bytes_that_disagree_with_the_dataset_checksum_are_not_mapped(tmp_path: Path) -> None:
    source = _write(tmp_path / "d.zarr")
    zarr.open_group(str(source), mode="r+")["data/point_cloud"][0] = 7.0  # checksums untouched
    with pytest.raises(ValueError, match=r"d.zarr/data/point_cloud: its bytes do not match"):
        ReplayBuffer.load(source, mmap_above_bytes=SMALL)
    assert not [n for n in _maps(rm.map_dir(source)) if ".tmp-" in n or n.endswith(".npy")]


def test_stale_maps_finds_the_maps_of_rebuilt_and_deleted_datasets(tmp_path: Path) -> None:
    kept, rebuilt = _write(tmp_path / "a.zarr"), _write(tmp_path / "b.zarr")
    for path in (kept, rebuilt):
        ReplayBuffer.load(path, mmap_above_bytes=SMALL)
    dead_fill = rm.map_dir(kept) / ".data-point_cloud-x.npy.tmp-999999-abcd"
    dead_fill.write_bytes(b"x" * 100)  # a filler killed before its first map
    _write(rebuilt, value=2.0)  # the demo cache was rebuilt at the same path
    assert rm.stale_maps(rm.map_dir(kept), remove=False) == [
        (dead_fill, 100, "temporary file of a fill that died")
    ]
    found = rm.stale_maps(rm.map_dir(rebuilt), remove=True)
    assert {p.suffix for p, _, _ in found} == {".npy", ".json"}
    assert all("rebuilt or changed dataset" in why for _, _, why in found)
    assert not any(p.exists() for p, _, _ in found)
    ReplayBuffer.load(rebuilt, mmap_above_bytes=SMALL)  # re-mapped on next use
    assert rm.stale_maps(rm.map_dir(rebuilt), remove=False) == []
