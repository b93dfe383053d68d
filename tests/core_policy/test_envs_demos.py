"""Expert demo generation on real MetaWorld: layout, success, cache hits and rebuilds."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest
import zarr

from core_policy.data import ReplayBuffer
from core_policy.envs import DatasetRef, get_benchmark
from core_policy.envs import demos as demos_module
from core_policy.envs.camera import PointCloudConfig
from core_policy.envs.metaworld import MetaWorldBenchmark, MetaWorldEnv

pytestmark = [pytest.mark.sim]

TASKS = ["button-press-topdown-v3", "handle-press-v3"]
SMALL = {"width": 48, "height": 48, "n_points": 64}


@pytest.fixture(scope="module")
def bench() -> MetaWorldBenchmark:
    b = get_benchmark("metaworld", point_cloud=SMALL)
    assert isinstance(b, MetaWorldBenchmark)
    return b


@pytest.fixture(scope="module")
def mixed(bench: MetaWorldBenchmark, tmp_path_factory: pytest.TempPathFactory) -> DatasetRef:
    return bench.make_dataset(TASKS, 2, 0, tmp_path_factory.mktemp("cache"), progress=False)


def test_layout_and_shapes(mixed: DatasetRef, bench: MetaWorldBenchmark) -> None:
    root = zarr.open_group(str(mixed.path), mode="r")
    t = root["data/action"].shape[0]
    assert root["data/point_cloud"].shape == (t, 64, 3)
    assert root["data/state"].shape == (t, bench.state_dim)
    assert root["data/action"].shape == (t, bench.action_dim)
    assert root["data/ee_pose"].shape == (t, 2, 4)
    ends = root["meta/episode_ends"][:]
    assert ends.dtype == np.int64 and ends[-1] == t and np.all(np.diff(ends) > 0)
    np.testing.assert_array_equal(root["meta/episode_task"][:], [0, 0, 1, 1])
    assert root.attrs["tasks"] == TASKS and root.attrs["digest"] == mixed.digest
    assert root.attrs["benchmark"] == "metaworld"
    assert mixed.digest == bench.dataset_digest(TASKS, 2, 0)
    buf = ReplayBuffer.load(mixed.path)  # the training side reads it
    assert buf.n_episodes == 4 and buf.tasks == TASKS


def test_kept_episodes_succeed_when_replayed(mixed: DatasetRef) -> None:
    """Open-loop replay of each stored action sequence from its seed reaches success."""
    root = zarr.open_group(str(mixed.path), mode="r")
    actions = root["data/action"][:]
    ends = root["meta/episode_ends"][:]
    starts = np.concatenate([[0], ends[:-1]])
    tasks = [root.attrs["tasks"][i] for i in root["meta/episode_task"][:]]
    for task, seed, s, e in zip(tasks, root.attrs["episode_seeds"], starts, ends, strict=True):
        env = MetaWorldEnv(task, PointCloudConfig(**SMALL))  # a fresh env replays the seed
        env.reset(seed)
        successes = [env.step(a)[1] for a in actions[s:e]]
        env.close()
        assert any(successes), f"{task} seed {seed} did not succeed"
        # stopped shortly after the first success (post_success_steps)
        assert len(successes) - (int(np.argmax(successes)) + 1) == 10


def test_second_request_is_a_cache_hit(
    mixed: DatasetRef, bench: MetaWorldBenchmark, monkeypatch: pytest.MonkeyPatch
) -> None:
    def no_generation(*args: object, **kwargs: object) -> None:
        raise AssertionError("cache hit expected, generator was called")

    monkeypatch.setattr("core_policy.envs.metaworld.collect_demos", no_generation)
    again = bench.make_dataset(TASKS, 2, 0, mixed.path.parent, progress=False)
    assert again == mixed


def _chunk_files(path: Path) -> list[Path]:
    return sorted(
        p
        for p in (path / "data" / "point_cloud").rglob("*")
        if p.is_file() and p.name != "zarr.json"
    )


@pytest.mark.parametrize("damage", ["marker", "chunk", "partial"])
def test_corrupted_cache_is_rebuilt(
    bench: MetaWorldBenchmark, tmp_path: Path, damage: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    calls = []
    real = demos_module.collect_demos

    def counting(*args: object, **kwargs: object):  # type: ignore[no-untyped-def]
        calls.append(1)
        return real(*args, **kwargs)  # type: ignore[arg-type]

    monkeypatch.setattr("core_policy.envs.metaworld.collect_demos", counting)
    ref = bench.make_dataset(["button-press-topdown-v3"], 1, 0, tmp_path, progress=False)
    good = zarr.open_group(str(ref.path), mode="r")["data/point_cloud"][:]
    if damage == "marker":  # attrs written but the completion marker missing
        root = zarr.open_group(str(ref.path), mode="r+")
        attrs = dict(root.attrs)
        attrs.pop("complete")
        root.attrs.clear()
        root.attrs.update(attrs)
    elif damage == "chunk":  # a chunk lost: zarr would silently read zeros
        _chunk_files(ref.path)[0].unlink()
    else:  # an interrupted copy: arrays missing
        shutil.rmtree(ref.path / "data" / "action")
    again = bench.make_dataset(["button-press-topdown-v3"], 1, 0, tmp_path, progress=False)
    assert again == ref and len(calls) == 2
    np.testing.assert_array_equal(zarr.open_group(str(ref.path))["data/point_cloud"][:], good)
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]  # no temp leftovers


def test_failing_expert_gives_clear_error(bench: MetaWorldBenchmark, tmp_path: Path) -> None:
    short = MetaWorldBenchmark(point_cloud=SMALL, max_demo_steps=3, max_attempts_factor=1)
    with pytest.raises(RuntimeError, match=r"handle-press-v3: the expert succeeded in only 0 of 3"):
        short.make_dataset("handle-press-v3", 1, 0, tmp_path, progress=False)
    assert not list(tmp_path.iterdir())


def test_digest_tracks_what_affects_data(bench: MetaWorldBenchmark) -> None:
    d = bench.dataset_digest(TASKS, 2, 0)
    assert d != bench.dataset_digest(TASKS[::-1], 2, 0)  # task ids change
    assert d != bench.dataset_digest(TASKS, 3, 0)
    assert d != bench.dataset_digest(TASKS, 2, 1)
    other_cam = MetaWorldBenchmark(point_cloud={**SMALL, "fovy_deg": 40.0})
    assert d != other_cam.dataset_digest(TASKS, 2, 0)
    with pytest.raises(ValueError, match="valid tasks are: assembly-v3"):
        bench.dataset_digest(["drawer-open"], 2, 0)


def test_expert_length_table_predicts_the_generated_demos(
    mixed: DatasetRef, bench: MetaWorldBenchmark, tmp_path: Path
) -> None:
    """Planning reads episode lengths from the versioned table without generating demos; they
    are exactly the lengths the generator then produces (same seeds, same keep-and-cut rule)."""
    generated = np.diff(ReplayBuffer.load(mixed.path).episode_ends, prepend=0).tolist()
    planned = bench.episode_lengths(TASKS, 2, 0, tmp_path / "empty-cache")
    assert planned is not None and planned[1].startswith("expert-length table")
    assert planned[0] == generated
    from_cache = bench.episode_lengths(TASKS, 2, 0, mixed.path.parent)
    assert from_cache == (generated, "demo cache")
    cut = get_benchmark("metaworld", point_cloud=SMALL, post_success_steps=40, max_demo_steps=90)
    longer = cut.episode_lengths(TASKS, 2, 0, tmp_path)
    assert longer is not None and max(longer[0]) <= 90
    assert all(b >= a for a, b in zip(generated, longer[0], strict=True))
    assert bench.episode_lengths(TASKS, 2, 39_999, tmp_path) is None  # seed not tabulated
