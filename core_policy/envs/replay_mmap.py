"""Memory-mapped copies of large replay arrays, so a paper-scale buffer is not held per run.

Why: at RoboTwin2.0 mixed scale (50 tasks x 50 demos x 1024 points) the point clouds alone are
several GB. Reading them into every training process costs that much anonymous memory per run,
and a node running k runs holds k copies. Compressed zarr chunks cannot be memory-mapped and
random windows touch random chunks, so the array is decompressed once, block by block, into an
uncompressed ``.npy`` file that every process maps read-only. Its pages live in the OS page cache:
shared by all runs on the node, read on demand, and reclaimable under memory pressure.

Where (:func:`map_dir`): ``<name>.mmap/`` in the demo cache that handed out the dataset (the work
directory's ``data/``, see :func:`use_map_dir`), else beside the dataset, each only when this
user alone can write there (:mod:`core_policy.envs.private_cache`), else in the per-user 0700
cache. Never a shared temporary directory: a map is trusted on reuse, and a file planted there
by another user would be trained on.

Trusted how: a map is filled under a file lock (concurrent runs decompress it once), into a
temporary name that is removed on any failure (an exception, Ctrl-C; a killed filler's leftover
is swept by the next fill and by ``ablate gc``) and renamed when complete. While filling, the
source bytes are hashed and compared with the dataset's own recorded checksum (the one
``replay_zarr.invalid_reason`` checks): a damaged or edited array is refused, not mapped. A
record beside the map (``.npy.json``) names its source, that array's files' stamp
(``replay_zarr.tree_stamp``) and the checksum; a map is reused only while the record matches
the source as it is now, so a rebuilt or edited dataset is re-mapped.
"""

from __future__ import annotations

import hashlib
import json
import os
import stat
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
from filelock import FileLock, Timeout

from core_policy.envs.private_cache import (
    UnsafeCacheError,
    is_private,
    private_subdir,
    user_cache_dir,
)
from core_policy.envs.replay_zarr import frame_blocks, tree_stamp

MMAP_ABOVE_BYTES = 256 << 20
"""Data arrays larger than this (256 MiB) are memory-mapped by default; smaller ones are read
(the embedded benchmark's datasets are a few MB; paper-scale point clouds are several GB)."""

MAP_SUFFIX = ".mmap"  # <dataset name>.mmap/: the folder of one dataset's maps
RECORD_SUFFIX = ".json"  # <map>.npy.json: what the map was filled from
TMP_MARK = ".tmp-"  # .<map>.npy.tmp-<pid>-<hex>: a fill in progress (or a dead one's leftover)
LEGACY_DIR = Path(tempfile.gettempdir()) / "core_policy-mmap"  # before: world-writable, shared

_MAP_DIRS: dict[str, Path] = {}  # resolved dataset path -> the demo cache that handed it out


def use_map_dir(dataset: str | Path, cache_dir: str | Path) -> None:
    """Keep this process's maps of ``dataset`` in ``cache_dir`` (the work directory's demo cache):
    a dataset used in place, such as a user's own zarr, need not sit in a directory of ours."""
    _MAP_DIRS[str(Path(dataset).resolve())] = Path(cache_dir).resolve()


def map_dir(path: str | Path) -> Path:
    """The private folder that holds the maps of the dataset at ``path`` (module docstring)."""
    resolved = Path(path).resolve()
    name = f"{resolved.name}{MAP_SUFFIX}"
    for parent in (_MAP_DIRS.get(str(resolved)), resolved.parent):
        try:
            if parent is not None:
                parent.mkdir(parents=True, exist_ok=True)  # a demo cache not yet written
                if is_private(parent):
                    return private_subdir(parent, name)
        except (UnsafeCacheError, OSError):
            continue  # e.g. a read-only dataset directory, or a planted folder
    return private_subdir(user_cache_dir("mmap"), name)


def _array_stamp(path: Path, name: str) -> str:
    """tree_stamp of the array's own files (a directory store), else of the whole store."""
    own = path / name
    return tree_stamp(own if own.exists() else path)


def _record_of(file: Path) -> Path:
    return file.with_name(file.name + RECORD_SUFFIX)


def _record(path: Path, name: str, checksum: str, file: Path) -> dict[str, Any]:
    return {
        "source": str(path.resolve()),
        "array": name,
        "stamp": _array_stamp(path, name),
        "checksum": checksum,
        "size": file.stat().st_size,
    }


def _reusable(file: Path, record: dict[str, Any], shape: tuple[int, ...]) -> bool:
    """The map is ours (a plain file), complete, and filled from the source as it is now."""
    try:
        st = os.lstat(file)
        saved = json.loads(_record_of(file).read_text())
        mapped = np.load(file, mmap_mode="r")
    except (OSError, ValueError):
        return False
    ours = stat.S_ISREG(st.st_mode) and st.st_uid == os.getuid()
    same = all(saved.get(k) == record[k] for k in ("source", "array", "stamp"))
    return (
        ours
        and same
        and saved.get("size") == st.st_size
        and mapped.shape == shape
        and mapped.dtype == np.float32
    )


def _temps(file: Path) -> list[Path]:
    """Temporary copies of ``file`` and of its record: a fill in progress, or a killed one's."""
    return sorted(file.parent.glob(f".{file.name}*{TMP_MARK}*"))


def _fill(file: Path, arr: Any, expected: str | None, where: str) -> str:
    """Decompress ``arr`` into ``file`` via a temporary name; the sha256 of the source bytes.

    The temporary file is removed whatever stops the fill (BaseException: Ctrl-C too), and a
    checksum that disagrees with the dataset's ``expected`` one leaves no map at all."""
    tmp = file.with_name(f".{file.name}{TMP_MARK}{os.getpid()}-{os.urandom(4).hex()}")
    h = hashlib.sha256()
    try:
        out = np.lib.format.open_memmap(tmp, mode="w+", dtype=np.float32, shape=tuple(arr.shape))
        start = 0
        for block in frame_blocks(arr):
            h.update(np.ascontiguousarray(block).data)
            out[start : start + len(block)] = block
            start += len(block)
        out.flush()
        del out
        checksum = h.hexdigest()
        if expected is not None and checksum != expected:
            raise ValueError(
                f"{where}: its bytes do not match the checksum recorded in the dataset "
                f"(damaged or edited after it was written); not mapped"
            )
        os.replace(tmp, file)
        return checksum
    finally:
        tmp.unlink(missing_ok=True)


def mapped_array(path: str | Path, name: str, arr: Any, attrs: dict[str, Any]) -> np.ndarray:
    """A read-only, memory-mapped float32 copy of the zarr array `arr` (dataset `path`, array
    `name` such as "data/point_cloud"), built on first use; a plain ndarray view of the map."""
    path = Path(path)
    shape = tuple(arr.shape)
    expected = (attrs.get("checksums") or {}).get(name)
    ident = f"{path.resolve()}|{name}|{shape}|{arr.dtype}|{expected or ''}"
    key = hashlib.sha256(ident.encode()).hexdigest()[:32]
    file = map_dir(path) / f"{name.replace('/', '-')}-{key}.npy"
    # Mapped under the lock too: `ablate gc` removes a stale map only while holding it.
    with FileLock(str(file) + ".lock"):
        wanted = {"source": str(path.resolve()), "array": name, "stamp": _array_stamp(path, name)}
        if not _reusable(file, wanted, shape):
            for leftover in _temps(file):  # a killed filler's (we hold the lock)
                leftover.unlink(missing_ok=True)
            _record_of(file).unlink(missing_ok=True)
            where = f"{path}/{name}"
            checksum = _fill(file, arr, None if expected is None else str(expected), where)
            record = _record_of(file)
            tmp = record.with_name(f".{record.name}{TMP_MARK}{os.getpid()}")
            tmp.write_text(json.dumps(_record(path, name, checksum, file)))
            os.replace(tmp, record)
        return np.asarray(np.load(file, mmap_mode="r"))


def stale_maps(folder: Path, remove: bool) -> list[tuple[Path, int, str]]:
    """(path, bytes, why) of what in one ``<dataset>.mmap/`` folder no run will map again: maps
    whose dataset is gone or changed since (rebuilt), maps without a record (an older version's
    or unfinished) and killed fills' temporary files; deleted when ``remove``. A map whose lock
    is held (being filled or checked right now) is left alone."""
    out: list[tuple[Path, int, str]] = []
    names = {f.name for f in folder.glob("*.npy")}
    for tmp in folder.glob(f".*{TMP_MARK}*"):  # a fill that died before its first map
        names.add(tmp.name[1:].split(TMP_MARK)[0].removesuffix(RECORD_SUFFIX))
    for file in (folder / n for n in sorted(names)):
        lock = FileLock(str(file) + ".lock", timeout=0)
        try:
            lock.acquire()
        except Timeout:
            continue
        try:
            why = _why_stale(file) if file.exists() else None
            if why is not None:
                out += _take([file, _record_of(file), *_temps(file)], why, remove)
            else:
                out += _take(_temps(file), "temporary file of a fill that died", remove)
        finally:
            lock.release()
    return out


def _why_stale(file: Path) -> str | None:
    try:
        saved = json.loads(_record_of(file).read_text())
        source, name = Path(saved["source"]), str(saved["array"])
    except (OSError, ValueError, KeyError, TypeError):
        return "map without a record (older version or unfinished)"
    if not source.exists():
        return f"map of a deleted dataset ({source.name})"
    if _array_stamp(source, name) != saved.get("stamp"):
        return f"map of a rebuilt or changed dataset ({source.name})"
    return None


def _take(paths: list[Path], why: str, remove: bool) -> list[tuple[Path, int, str]]:
    out = []
    for p in paths:
        try:
            size = os.lstat(p).st_size
            if remove:
                p.unlink()
        except FileNotFoundError:
            continue
        out.append((p, size, why))
    return out


def legacy_maps(remove: bool, min_age_s: float = 3600.0) -> list[tuple[Path, int, str]]:
    """This user's files in the shared temporary folder older versions mapped into: nothing
    reads them any more (untouched for ``min_age_s``, in case an older version still runs)."""
    if not LEGACY_DIR.is_dir() or LEGACY_DIR.is_symlink():
        return []
    mine = []
    for p in sorted(LEGACY_DIR.iterdir()):
        st = os.lstat(p)
        ours = stat.S_ISREG(st.st_mode) and st.st_uid == os.getuid()
        if ours and time.time() - st.st_mtime > min_age_s:
            mine.append(p)
    return _take(mine, "map in the shared temporary directory (older version)", remove)
