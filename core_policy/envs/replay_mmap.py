"""Memory-mapped copies of large replay arrays, so a paper-scale buffer is not held per run.

Why: at RoboTwin2.0 mixed scale (50 tasks x 50 demos x 1024 points) the point clouds alone are
several GB. Reading them into every training process costs that much anonymous memory per run,
and a node running k runs holds k copies. Compressed zarr chunks cannot be memory-mapped and
random windows touch random chunks, so the array is decompressed once, block by block, into an
uncompressed ``.npy`` file that every process maps read-only. Its pages live in the OS page cache:
shared by all runs on the node, read on demand, and reclaimable under memory pressure.

The file is named by the array's checksum (the dataset's own ``checksums`` attribute, else the
zarr's path, shape and modification time), written to a temporary name and renamed, under a file
lock so concurrent runs decompress it once. It lives next to the dataset (``<name>.mmap/``) when
that directory is writable, else in the system temporary directory.
"""

from __future__ import annotations

import hashlib
import os
import tempfile
import uuid
from pathlib import Path
from typing import Any

import numpy as np
from filelock import FileLock

from core_policy.envs.replay_zarr import frame_blocks

MMAP_ABOVE_BYTES = 256 << 20
"""Data arrays larger than this (256 MiB) are memory-mapped by default; smaller ones are read
(the embedded benchmark's datasets are a few MB; paper-scale point clouds are several GB)."""


def _key(path: Path, name: str, arr: Any, attrs: dict[str, Any]) -> str:
    checksum = (attrs.get("checksums") or {}).get(name)
    if checksum:
        return str(checksum)[:32]
    meta = Path(path) / name / "zarr.json"
    mtime = meta.stat().st_mtime_ns if meta.exists() else 0
    ident = f"{Path(path).resolve()}|{name}|{arr.shape}|{arr.dtype}|{mtime}"
    return hashlib.sha256(ident.encode()).hexdigest()[:32]


def _cache_dir(path: Path) -> Path:
    beside = path.parent / f"{path.name}.mmap"
    try:
        beside.mkdir(exist_ok=True)
        if os.access(beside, os.W_OK):
            return beside
    except OSError:
        pass
    fallback = Path(tempfile.gettempdir()) / "core_policy-mmap"
    fallback.mkdir(exist_ok=True)
    return fallback


def _valid(file: Path, shape: tuple[int, ...], dtype: np.dtype) -> bool:
    try:
        mapped = np.load(file, mmap_mode="r")
    except (OSError, ValueError):
        return False
    return mapped.shape == shape and mapped.dtype == dtype


def mapped_array(path: str | Path, name: str, arr: Any, attrs: dict[str, Any]) -> np.ndarray:
    """A read-only, memory-mapped float32 copy of the zarr array `arr` (dataset `path`, array
    `name` such as "data/point_cloud"), built on first use; a plain ndarray view of the map."""
    path = Path(path)
    shape, dtype = tuple(arr.shape), np.dtype(np.float32)
    folder = _cache_dir(path)
    file = folder / f"{name.replace('/', '-')}-{_key(path, name, arr, attrs)}.npy"
    with FileLock(str(file) + ".lock"):
        if not _valid(file, shape, dtype):
            tmp = file.with_name(f".{file.name}.tmp-{uuid.uuid4().hex[:8]}")
            try:
                out = np.lib.format.open_memmap(tmp, mode="w+", dtype=dtype, shape=shape)
                start = 0
                for block in frame_blocks(arr):
                    out[start : start + len(block)] = block
                    start += len(block)
                out.flush()
                del out
                os.replace(tmp, file)
            finally:
                tmp.unlink(missing_ok=True)
    return np.asarray(np.load(file, mmap_mode="r"))
