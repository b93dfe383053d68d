"""Write, validate and cache DP3-layout replay buffers (zarr); layout in README.md ("Benchmarks").

Why a content-keyed cache: generating demonstrations costs minutes per task on a CPU, and every
variant x seed of a study trains on the same data. The cache key is a digest of everything that
affects the data, so a second request is a hit and a changed camera or generator is a miss.

Why atomic: a dataset is written into a temporary directory next to its final place and renamed
once complete, so a crash or a concurrent writer never leaves a half-written dataset under the
final name. On top of that the root attributes carry a completion marker and per-array checksums,
written last; a dataset that lacks them, whose shapes disagree or whose bytes changed is rebuilt.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import shutil
import time
import uuid
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from core_policy.digest import sha256_of

DATA_KEYS = ("point_cloud", "state", "action", "ee_pose")
# Rendered colour frames (T, H, W, 3) uint8, beside the point clouds: only in datasets of a
# benchmark asked to render them (a 2-D image policy's observation, e.g. MetaWorld image_size).
IMAGE_KEY = "image"
META_KEYS = ("episode_ends", "episode_task")
_CHUNK_FRAMES = 100  # frames per chunk: ~600 KB of 512-point clouds, a good read granularity


@dataclass
class Episode:
    """One demonstration, frame-aligned: frame t is observed, then action t is taken."""

    point_cloud: np.ndarray  # (T, P, 3) float32
    state: np.ndarray  # (T, D_s) float32
    action: np.ndarray  # (T, A) float32
    ee_pose: np.ndarray  # (T, 2, 4) float32
    task_index: int  # index into the dataset's task list
    seed: int | None = None  # simulator seed it was recorded from (stored in attrs, for replays)
    image: np.ndarray | None = None  # (T, H, W, 3) uint8 rendered frames, where asked for

    def __post_init__(self) -> None:
        t = self.action.shape[0]
        for key in (*DATA_KEYS, IMAGE_KEY):
            arr = getattr(self, key)
            if arr is not None and arr.shape[0] != t:
                raise ValueError(f"episode {key} has {arr.shape[0]} frames, action has {t}")
        if t == 0:
            raise ValueError("an episode needs at least one frame")


def digest_of(spec: dict[str, Any]) -> str:
    """sha256 hex of the canonical JSON of `spec` (core_policy.digest)."""
    return sha256_of(spec)


def frame_blocks(arr: Any, frames: int = _CHUNK_FRAMES * 10) -> Iterator[np.ndarray]:
    """Consecutive blocks of `frames` leading-axis rows of an in-memory, memory-mapped or zarr
    array, as numpy arrays: whole-array passes (checksums, normalizer limits) then hold one block
    in memory instead of the array (gigabytes at paper scale)."""
    for start in range(0, arr.shape[0], frames):
        yield np.asarray(arr[start : start + frames])


def array_checksum(arr: Any) -> str:
    """sha256 hex of an array's bytes (C order), streamed block by block (same digest as hashing
    the whole array at once)."""
    h = hashlib.sha256()
    for block in frame_blocks(arr):
        h.update(np.ascontiguousarray(block).data)
    return h.hexdigest()


def tree_stamp(path: Path) -> str:
    """sha256 of every file's relative path, size and modification time under ``path`` (a
    directory store, or one file): any rewrite of a chunk through the filesystem changes it.
    Re-checking it costs a stat per file, not a read of the data."""
    path = Path(path)
    entries: list[list[Any]] = []
    if path.is_file():
        st = path.stat()
        entries.append(["", st.st_size, st.st_mtime_ns])
    for folder, dirs, files in os.walk(path):
        dirs.sort()
        for name in sorted(files):
            st = os.stat(os.path.join(folder, name))
            rel = os.path.relpath(os.path.join(folder, name), path)
            entries.append([rel, st.st_size, st.st_mtime_ns])
    return sha256_of(entries)


_CONTENT: dict[tuple[str, str], dict[str, str]] = {}  # (resolved path, tree_stamp) -> checksums


def content_checksums(path: Path) -> dict[str, str]:
    """array_checksum of every array of the zarr at ``path``, keyed like open_arrays.

    Why remembered: a run key follows a dataset's content, and hashing a paper-scale dataset
    means decompressing gigabytes at every plan and in every run. The result is kept per
    (path, tree_stamp), in this process and in the per-user private cache (a file another user
    could not have written), so a later call re-stats the files and re-reads them only after
    they changed.
    """
    resolved = Path(path).resolve()
    stamp = tree_stamp(resolved)
    memo = (str(resolved), stamp)
    if memo not in _CONTENT:
        record = _content_record(resolved)
        sums = _read_record(record, resolved, stamp)
        if sums is None:
            sums = {name: array_checksum(arr) for name, arr in open_arrays(resolved).items()}
            if record is not None and tree_stamp(resolved) == stamp:  # unchanged while hashed
                _write_record(record, {"path": str(resolved), "stamp": stamp, "checksums": sums})
        _CONTENT[memo] = sums
    return dict(_CONTENT[memo])


def _content_record(resolved: Path) -> Path | None:
    from core_policy.envs.private_cache import user_cache_dir

    try:
        return user_cache_dir("zarr-content") / f"{sha256_of(str(resolved))}.json"
    except OSError:  # no private cache here (read-only home, unsafe directory): compute
        return None


def _read_record(record: Path | None, resolved: Path, stamp: str) -> dict[str, str] | None:
    """The remembered checksums, only for this path at this stamp; unreadable = absent."""
    if record is None:
        return None
    try:
        saved = json.loads(record.read_text())
        if saved["path"] == str(resolved) and saved["stamp"] == stamp:
            return {str(k): str(v) for k, v in saved["checksums"].items()}
    except (OSError, ValueError, KeyError, TypeError, AttributeError):
        pass
    return None


def _write_record(record: Path, data: dict[str, Any]) -> None:
    tmp = record.with_name(f".{record.name}.tmp-{os.getpid()}-{uuid.uuid4().hex[:8]}")
    try:
        tmp.write_text(json.dumps(data))
        os.replace(tmp, record)
    except OSError:
        pass  # a cache: the next call hashes again
    finally:
        tmp.unlink(missing_ok=True)


def write_replay(
    path: Path, episodes: Sequence[Episode], tasks: Sequence[str], attrs: dict[str, Any]
) -> None:
    """Write `episodes` as one DP3-layout zarr at `path` (not atomic; see build_cached)."""
    if not episodes:
        raise ValueError("no episodes to write")
    arrays: dict[str, np.ndarray] = {
        f"data/{key}": np.concatenate([getattr(e, key) for e in episodes]).astype(np.float32)
        for key in DATA_KEYS
    }
    rendered = [e.image is not None for e in episodes]
    if any(rendered) and not all(rendered):
        raise ValueError(
            f"{sum(rendered)} of {len(episodes)} episodes have rendered images: a dataset has "
            f"them for every frame or not at all"
        )
    if all(rendered):  # colour frames stay uint8 (4x smaller)
        images = [e.image for e in episodes if e.image is not None]
        arrays[f"data/{IMAGE_KEY}"] = np.concatenate(images)
    arrays["meta/episode_ends"] = np.cumsum([e.action.shape[0] for e in episodes], dtype=np.int64)
    arrays["meta/episode_task"] = np.array([e.task_index for e in episodes], dtype=np.int64)
    import zarr  # here, not at import: dataset digests need no zarr

    root = zarr.open_group(str(path), mode="w")
    groups = {"data": root.create_group("data"), "meta": root.create_group("meta")}
    for name, arr in arrays.items():
        group, key = name.split("/")
        chunks = (min(_CHUNK_FRAMES, arr.shape[0]), *arr.shape[1:])
        groups[group].create_array(key, data=arr, chunks=chunks)
    extra: dict[str, Any] = {"tasks": list(tasks)}
    if all(e.seed is not None for e in episodes):
        extra["episode_seeds"] = [int(e.seed) for e in episodes]  # type: ignore[arg-type]
    root.attrs.update({**attrs, **extra})
    # Written last: a dataset without the marker is incomplete by definition.
    root.attrs.update(
        {"complete": True, "checksums": {name: array_checksum(a) for name, a in arrays.items()}}
    )


def open_arrays(path: Path, groups: Sequence[str] = ("data", "meta")) -> dict[str, Any]:
    """The arrays of a DP3-layout zarr, keyed "data/<key>" and "meta/<key>" (present ones only):
    meta arrays read into memory (a few numbers per episode), data arrays as lazy zarr arrays
    (shape, dtype, slicing) that are read only where sliced."""
    import zarr  # here, not at import: dataset digests need no zarr

    root = zarr.open_group(str(path), mode="r")
    out: dict[str, Any] = {}
    for group, keys in (("data", (*DATA_KEYS, IMAGE_KEY)), ("meta", META_KEYS)):
        if group not in groups or group not in root:
            continue
        for key in keys:
            if key in root[group]:
                arr = root[group][key]
                out[f"{group}/{key}"] = np.asarray(arr[...]) if group == "meta" else arr
    return out


def check_layout(arrays: dict[str, np.ndarray], n_tasks: int) -> str | None:
    """Why the arrays break the DP3 layout contract, or None when they follow it."""
    required = ("data/point_cloud", "data/state", "data/action", "meta/episode_ends")
    missing = [n for n in required if n not in arrays]
    if missing:
        return f"missing arrays {missing}"
    t = arrays["data/action"].shape[0]
    for name in (f"data/{k}" for k in (*DATA_KEYS, IMAGE_KEY)):
        if name in arrays and arrays[name].shape[0] != t:
            return f"{name} has {arrays[name].shape[0]} frames, data/action has {t}"
    pc = arrays["data/point_cloud"]
    if pc.ndim != 3 or pc.shape[2] != 3:
        return f"data/point_cloud must be (T, P, 3), got {pc.shape}"
    image = arrays.get(f"data/{IMAGE_KEY}")
    if image is not None and (image.ndim != 4 or image.shape[3] != 3):
        return f"data/{IMAGE_KEY} must be (T, H, W, 3), got {image.shape}"
    if image is not None and image.dtype != np.uint8:
        return f"data/{IMAGE_KEY} must be uint8 colour values 0-255, got {image.dtype}"
    if "data/ee_pose" in arrays and arrays["data/ee_pose"].shape[1:] != (2, 4):
        return f"data/ee_pose must be (T, 2, 4), got {arrays['data/ee_pose'].shape}"
    ends = arrays["meta/episode_ends"]
    increasing = ends.ndim == 1 and len(ends) > 0 and ends[0] > 0 and np.all(np.diff(ends) > 0)
    if not increasing or ends[-1] != t:
        return f"meta/episode_ends must increase strictly and end at T={t}, got {ends[:5]}..."
    if "meta/episode_task" in arrays:
        task = arrays["meta/episode_task"]
        if task.shape != ends.shape:
            return f"meta/episode_task has {task.shape[0]} entries for {ends.shape[0]} episodes"
        if task.size and (task.min() < 0 or task.max() >= n_tasks):
            return f"meta/episode_task out of range for {n_tasks} tasks"
    return None


def invalid_reason(path: Path, digest: str) -> str | None:
    """Why the cached dataset at `path` cannot be used, or None when it is complete and intact."""
    if not path.exists():
        return "missing"
    try:
        import zarr

        root = zarr.open_group(str(path), mode="r")
        attrs = dict(root.attrs)
        if not attrs.get("complete"):
            return "no completion marker"
        if attrs.get("digest") != digest:
            return f"digest {attrs.get('digest')} != {digest}"
        arrays = open_arrays(path)
    except Exception as exc:  # unreadable metadata or chunks: corrupted
        return f"unreadable ({type(exc).__name__}: {exc})"
    problem = check_layout(arrays, len(attrs.get("tasks", [])))
    if problem:
        return problem
    sums = attrs.get("checksums", {})
    for name, arr in arrays.items():
        try:
            ok = sums.get(name) == array_checksum(arr)
        except Exception as exc:  # a chunk that cannot be read or decoded: corrupted
            return f"unreadable {name} ({type(exc).__name__}: {exc})"
        if not ok:
            return f"checksum mismatch in {name}"
    return None


def build_cached(
    final: Path,
    digest: str,
    build: Callable[[], tuple[Iterable[Episode], Sequence[str], dict[str, Any]]],
) -> Path:
    """Return `final` if it holds a valid dataset with `digest`, else build it atomically:
    written next to `final` in a temporary directory, checked, then renamed into place, so a
    reader never sees a half-written dataset. The one writer of DP3-layout zarrs.

    build() returns (episodes, tasks, attrs); attrs gets "digest" added.
    """
    if invalid_reason(final, digest) is None:
        return final
    final.parent.mkdir(parents=True, exist_ok=True)
    episodes, tasks, attrs = build()
    tmp = final.parent / f".{final.name}.tmp-{os.getpid()}-{uuid.uuid4().hex[:8]}"
    try:
        write_replay(tmp, list(episodes), tasks, {**attrs, "digest": digest})
        if final.exists():
            # Invalid leftover (or a concurrent writer's finished copy, which is identical).
            if invalid_reason(final, digest) is None:
                shutil.rmtree(tmp)
                return final
            stale = final.parent / f".{final.name}.stale-{uuid.uuid4().hex[:8]}"
            os.replace(final, stale)
            shutil.rmtree(stale, ignore_errors=True)
        try:
            os.replace(tmp, final)
        except OSError:
            # A concurrent writer renamed its copy first; theirs is as good as ours if valid.
            if invalid_reason(final, digest) is not None:
                raise
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)
    return final


def tree_bytes(path: Path) -> int:
    """Bytes of the files under ``path`` (or of the file), symlinks not followed."""
    if not path.is_dir() or path.is_symlink():
        return os.lstat(path).st_size
    return sum(
        os.lstat(os.path.join(folder, f)).st_size
        for folder, _, files in os.walk(path)
        for f in files
    )


_LEFTOVER = re.compile(r"^\.(?P<name>.+)\.(?:tmp-(?P<pid>\d+)-|stale-)[0-9a-f]{8}$")


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except OSError:  # someone else's process (EPERM): alive
        return True
    return True


def build_leftovers(folder: Path, idle_s: float = 600.0) -> list[tuple[Path, str]]:
    """(path, why) of what build_cached left in the demo cache ``folder`` when its process was
    killed: stale copies it was deleting, and temporary copies whose writer (the pid in the
    name) is gone on this machine and that nothing touched for ``idle_s`` (the folder may be
    shared with other machines, whose pids mean nothing here). Nothing reads them."""
    out: list[tuple[Path, str]] = []
    for p in sorted(folder.glob(".*")) if folder.is_dir() else []:
        m = _LEFTOVER.match(p.name)
        if m is None:
            continue
        if m["pid"] is None:
            out.append((p, "stale demo cache left by an interrupted rebuild"))
            continue
        newest = max(
            (os.lstat(os.path.join(d, f)).st_mtime for d, _, fs in os.walk(p) for f in fs),
            default=os.lstat(p).st_mtime,
        )
        if not _pid_alive(int(m["pid"])) and time.time() - newest > idle_s:
            out.append((p, f"partial demo cache of a dead writer (pid {m['pid']})"))
    return out
