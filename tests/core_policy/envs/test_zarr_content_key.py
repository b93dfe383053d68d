"""A zarr dataset's run keys follow its content, not only its own `digest` attribute (issue 23,
item 6): data edited in place is refused (recorded checksums) or re-keyed (none recorded), an
intact file keeps the keys it always had, and the content hash is remembered per file version.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import zarr

from core_policy.envs import dataset_digest, get_benchmark
from core_policy.envs import replay_zarr as rz
from core_policy.envs.zarr_benchmark import DatasetChangedError

pytestmark = pytest.mark.fast


@pytest.fixture(autouse=True)
def user_cache(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    monkeypatch.setenv("CORE_POLICY_CACHE_DIR", str(tmp_path / "user-cache"))
    return tmp_path / "user-cache"


@pytest.fixture
def source(tmp_path: Path) -> Path:
    eps = [
        rz.Episode(
            point_cloud=np.full((6, 8, 3), i, np.float32), state=np.full((6, 3), i, np.float32),
            action=np.full((6, 2), i, np.float32), ee_pose=np.zeros((6, 2, 4), np.float32),
            task_index=0,
        )
        for i in range(2)
    ]  # fmt: skip
    rz.write_replay(tmp_path / "d.zarr", eps, ["t"], {"digest": "recorded-digest"})
    return tmp_path / "d.zarr"


def _key(path: Path) -> str:
    return dataset_digest("zarr", ["t"], 2, 0, path=path)


def test_an_intact_file_keeps_its_digest_attribute_as_its_key(source: Path) -> None:
    assert _key(source) == "recorded-digest"


def test_data_edited_without_its_digest_is_refused_with_a_clear_error(source: Path) -> None:
    zarr.open_group(str(source), mode="r+")["data/state"][0] = 9.0  # digest attr untouched
    with pytest.raises(DatasetChangedError) as caught:
        get_benchmark("zarr", path=source)
    message = str(caught.value)
    assert str(source) in message and "data/state" in message
    assert "'digest' attribute no longer names this data" in message


def test_without_recorded_checksums_the_key_follows_the_content(source: Path) -> None:
    root = zarr.open_group(str(source), mode="r+")
    del root.attrs["checksums"]  # a converted file: a digest attribute, nothing to check it by
    before = _key(source)
    assert before != "recorded-digest"
    root["data/action"][3] = 5.0
    after = _key(source)
    assert after != before
    root["data/action"][3] = 0.0  # the original bytes again: the original key
    assert _key(source) == before


def test_the_content_hash_is_remembered_per_version_of_the_files(
    source: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    calls: list[int] = []
    real = rz.array_checksum
    monkeypatch.setattr(rz, "array_checksum", lambda arr: calls.append(1) or real(arr))
    _key(source)
    hashed = len(calls)
    assert hashed > 0
    rz._CONTENT.clear()  # a new process: only the per-user record remains
    _key(source)
    assert len(calls) == hashed  # files unchanged: re-stat, no re-read
    zarr.open_group(str(source), mode="r+")["data/state"][1] = 0.0  # same value, new mtime
    _key(source)
    assert len(calls) == 2 * hashed
