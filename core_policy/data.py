"""Demonstration data: a zarr replay buffer in DP3's layout and a padded window sampler.

Layout (README.md, "Benchmarks"): data/{point_cloud,state,action,ee_pose}, meta/{episode_ends,
episode_task}, root attrs {"tasks", ...}. The buffer is read into memory (embedded datasets are
small, and vectorised numpy gathers make batching nearly free next to the model), except arrays
too large to hold per run (paper-scale point clouds), which are memory-mapped (replay_mmap).

``iterate_batches`` is the training loop's data path: the sampler's batches, assembled by a
background thread up to ``prefetch`` batches ahead of the step (in pinned memory for a CUDA
run), so a GPU is not left waiting on numpy gathers. The thread only moves the same gathers out
of the step's way: the batches and their order are exactly ``WindowSampler.iterate``'s.
"""

from __future__ import annotations

import os
import queue
import threading
from collections.abc import Callable, Generator, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
import zarr

from core_policy.digest import sha256_of
from core_policy.envs.replay_mmap import MMAP_ABOVE_BYTES, mapped_array
from core_policy.envs.replay_zarr import (
    DATA_KEYS,
    IMAGE_KEY,
    Episode,
    array_checksum,
    build_cached,
    check_layout,
)


@dataclass
class ReplayBuffer:
    point_cloud: np.ndarray  # (T, P, 3) float32
    state: np.ndarray  # (T, D_s) float32
    action: np.ndarray  # (T, A) float32
    ee_pose: np.ndarray  # (T, 2, 4) float32: per gripper slot xyz + gripper scalar
    episode_ends: np.ndarray  # (E,) int64, exclusive
    episode_task: np.ndarray  # (E,) int64
    attrs: dict[str, Any]
    image: np.ndarray | None = None  # (T, H, W, 3) uint8 rendered frames, where the data has them

    @property
    def n_episodes(self) -> int:
        return len(self.episode_ends)

    @property
    def episode_starts(self) -> np.ndarray:
        return np.concatenate([[0], self.episode_ends[:-1]]).astype(np.int64)

    @property
    def tasks(self) -> list[str]:
        return list(self.attrs.get("tasks", []))

    @classmethod
    def load(
        cls, path: str | Path, mmap_above_bytes: int | None = None, images: bool = True
    ) -> ReplayBuffer:
        """Read the buffer at `path`; data arrays over `mmap_above_bytes` (default
        MMAP_ABOVE_BYTES, or $CORE_POLICY_MMAP_ABOVE_BYTES) are memory-mapped instead of read
        (replay_mmap says why), so only the windows a batch gathers are ever copied."""
        if mmap_above_bytes is None:
            mmap_above_bytes = int(os.environ.get("CORE_POLICY_MMAP_ABOVE_BYTES", MMAP_ABOVE_BYTES))
        root = zarr.open_group(str(path), mode="r")
        attrs = dict(root.attrs)
        data: dict[str, np.ndarray] = {}
        for k in DATA_KEYS:
            arr = root["data"][k]
            if int(np.prod(arr.shape)) * 4 > mmap_above_bytes:
                data[k] = mapped_array(path, f"data/{k}", arr, attrs)
            else:
                data[k] = np.asarray(arr[...], dtype=np.float32)
        if images and IMAGE_KEY in root["data"]:  # uint8, read as stored (images=False: skipped)
            data[IMAGE_KEY] = np.asarray(root["data"][IMAGE_KEY][...])  # dtype: validate()
        ends = np.asarray(root["meta"]["episode_ends"][:], dtype=np.int64)
        meta = root["meta"]
        task = (
            np.asarray(meta["episode_task"][:], dtype=np.int64)
            if "episode_task" in meta
            else np.zeros(len(ends), dtype=np.int64)
        )
        buf = cls(**data, episode_ends=ends, episode_task=task, attrs=attrs)
        buf.validate(path)
        return buf

    def validate(self, where: str | Path = "<memory>") -> None:
        """Raise ValueError naming the file and the inconsistent array (the one layout check,
        replay_zarr.check_layout, that the dataset cache applies too)."""
        arrays = {f"data/{k}": getattr(self, k) for k in DATA_KEYS}
        if self.image is not None:
            arrays[f"data/{IMAGE_KEY}"] = self.image
        arrays |= {"meta/episode_ends": self.episode_ends, "meta/episode_task": self.episode_task}
        n_tasks = len(self.tasks) or int(self.episode_task.max(initial=-1)) + 1
        reason = check_layout(arrays, n_tasks)
        if reason is not None:
            raise ValueError(f"{where}: {reason}")


def write_replay_buffer(
    path: str | Path,
    episodes: Sequence[dict[str, np.ndarray]],
    episode_task: Sequence[int] | None = None,
    attrs: dict[str, Any] | None = None,
) -> Path:
    """Write episodes (dicts of DATA_KEYS arrays, and `image` where rendered; time first)
    atomically: temp dir + rename.

    A reader never sees a half-written buffer: either the old path is absent or it is complete.
    The zarr itself is written by the benchmarks' writer (completion marker and checksums).
    """
    path = Path(path)
    tasks = episode_task if episode_task is not None else [0] * len(episodes)
    eps = [
        Episode(
            **{k: np.asarray(ep[k]) for k in DATA_KEYS},
            task_index=int(t),
            image=np.asarray(ep[IMAGE_KEY]) if IMAGE_KEY in ep else None,
        )
        for ep, t in zip(episodes, tasks, strict=True)
    ]
    meta = dict(attrs or {})
    names = meta.pop("tasks", [f"task-{i}" for i in range(max(tasks) + 1)])
    content = [
        [array_checksum(getattr(e, k)) for k in DATA_KEYS]
        + [e.task_index]
        + ([array_checksum(e.image)] if e.image is not None else [])
        for e in eps
    ]
    digest = sha256_of({"episodes": content, "tasks": list(names), "attrs": meta})
    return build_cached(path, digest, lambda: (eps, names, meta))


def window_indices(
    length: int, n_obs: int, horizon: int, n_action: int, offsets: Sequence[int], anchor_stride: int
) -> tuple[np.ndarray, np.ndarray]:
    """Frame indices of one episode's windows and of their future targets, episode-relative.

    Returns (W, H) window frames (edges padded by repeating edge frames) and (W, K) future
    frames t + offset, *unclipped* (t = the window's current frame); frames past the episode's
    end (>= length) are clipped to its last frame by the caller.
    """
    pad_before, pad_after = n_obs - 1, n_action - 1
    first, last = -pad_before, length - horizon + pad_after
    window_starts = np.arange(first, max(first, last) + 1)[::anchor_stride]  # (W,)
    rel = np.clip(window_starts[:, None] + np.arange(horizon)[None, :], 0, length - 1)  # (W, H)
    cur = np.clip(window_starts + n_obs - 1, 0, length - 1)  # (W,)
    return rel, cur[:, None] + np.asarray(offsets, dtype=np.int64)[None, :]  # (W, K)


def clipped_fraction(
    lengths: Sequence[int],
    n_obs: int,
    horizon: int,
    n_action: int,
    offsets: Sequence[int],
    anchor_stride: int = 1,
) -> float:
    """Fraction of the (window, offset) future targets that fall past their episode's end.

    Those targets become the episode's last frame instead of a real future frame, so a high
    fraction means an offset set mostly supervises "where the episode ends".
    """
    clipped = total = 0
    for length in lengths:
        _, future = window_indices(length, n_obs, horizon, n_action, offsets, anchor_stride)
        clipped += int((future > length - 1).sum())
        total += future.size
    return clipped / total if total else 0.0


class WindowSampler:
    """DP3-style windows: H frames per sample, episode edges padded by repeating edge frames.

    pad_before = n_obs - 1 and pad_after = n_action - 1, so that the current frame
    t = start + n_obs - 1 ranges over every frame of every episode. ``anchor_stride`` keeps
    every k-th window start (the paper's stride-4 anchors) while each window stays contiguous.
    Future targets index the original frames at t + offset, clipped to the episode's last frame.
    """

    def __init__(
        self,
        buffer: ReplayBuffer,
        n_obs: int,
        horizon: int,
        n_action: int,
        offsets: Sequence[int],
        anchor_stride: int = 1,
        episodes: Sequence[int] | None = None,
        images: bool = False,
    ) -> None:
        # images: gather the rendered frames into each batch (only a policy that reads them,
        # encoder.observation "image", asks: for the others they would be copied for nothing)
        self.buffer, self.n_obs, self.horizon = buffer, n_obs, horizon
        self.images = images
        self.offsets = np.asarray(offsets, dtype=np.int64)
        starts, ends = buffer.episode_starts, buffer.episode_ends
        chosen = range(buffer.n_episodes) if episodes is None else episodes
        frame_idx, future, task = [], [], []
        for e in chosen:
            s = int(starts[e])
            length = int(ends[e]) - s
            rel, fut = window_indices(length, n_obs, horizon, n_action, offsets, anchor_stride)
            frame_idx.append(s + rel)
            future.append(s + np.minimum(fut, length - 1))
            task.append(np.full(len(rel), buffer.episode_task[e], dtype=np.int64))
        self.frame_idx = np.concatenate(frame_idx)  # (W, H) buffer indices
        self.future_idx = np.concatenate(future)  # (W, K) buffer indices
        self.task = np.concatenate(task)  # (W,)

    def __len__(self) -> int:
        return len(self.frame_idx)

    def batch(self, rows: np.ndarray) -> dict[str, Any]:
        """Gather windows ``rows`` into the policy's batch layout (torch tensors)."""
        b = self.buffer
        idx = self.frame_idx[rows]  # (B, H)
        obs_idx = idx[:, : self.n_obs]  # (B, N)
        obs = {
            "point_cloud": torch.from_numpy(b.point_cloud[obs_idx]),  # (B, N, P, 3)
            "state": torch.from_numpy(b.state[obs_idx]),  # (B, N, D_s)
            "task_id": torch.from_numpy(self.task[rows]),  # (B,)
        }
        if self.images:
            if b.image is None:
                raise ValueError(
                    "the policy reads images (encoder.observation 'image') but the dataset has "
                    "no data/image: build it with a benchmark that renders frames (MetaWorld: "
                    "image_size)"
                )
            obs[IMAGE_KEY] = torch.from_numpy(b.image[obs_idx])  # (B, N, H, W, 3) uint8
        return {
            "obs": obs,
            "action": torch.from_numpy(b.action[idx]),  # (B, H, A)
            "future": torch.from_numpy(b.ee_pose[self.future_idx[rows]]),  # (B, K, 2, 4)
        }

    def iterate(
        self, batch_size: int, rng: np.random.Generator, drop_last: bool = False
    ) -> Generator[dict[str, Any], None, None]:
        order = rng.permutation(len(self))
        stop = len(order) - (len(order) % batch_size if drop_last else 0)
        for i in range(0, stop, batch_size):
            rows = order[i : i + batch_size]
            if len(rows):
                yield self.batch(rows)


Batch = dict[str, Any]


def pin_batch(batch: Batch) -> Batch:
    """The batch with every tensor in page-locked memory, so its host-to-GPU copy can run
    asynchronously (``non_blocking=True``) while the GPU is still busy with the previous step."""
    return {k: pin_batch(v) if isinstance(v, dict) else v.pin_memory() for k, v in batch.items()}


def iterate_batches(
    sampler: WindowSampler,
    batch_size: int,
    rng: np.random.Generator,
    *,
    prefetch: int = 0,
    pin_memory: bool = False,
) -> Generator[Batch, None, None]:
    """``sampler.iterate(batch_size, rng)``, prepared ``prefetch`` batches ahead by one thread.

    ``prefetch=0`` is the plain path (each batch gathered when the step asks for it). A thread
    rather than DataLoader worker processes: the gathers are numpy fancy indexing, which
    releases the GIL, so one thread overlaps them with the step at no copy cost, where workers
    would send every batch through shared memory once more (bench/data_throughput.py measures
    both). Close the iterator (or exhaust it) to stop the thread; an error in the thread is
    raised here, at the batch it would have produced.
    """
    batches = sampler.iterate(batch_size, rng)
    transform = pin_batch if pin_memory else None
    if prefetch <= 0:
        return batches if transform is None else (transform(b) for b in batches)
    return _prefetched(batches, prefetch, transform)


_DONE = object()


def _prefetched(
    source: Iterator[Batch], depth: int, transform: Callable[[Batch], Batch] | None
) -> Generator[Batch, None, None]:
    """Yield ``source``'s items in order, produced by a daemon thread at most ``depth`` ahead."""
    ready: queue.Queue[Any] = queue.Queue(maxsize=depth)
    stop = threading.Event()

    def put(item: Any) -> bool:
        while not stop.is_set():
            try:
                ready.put(item, timeout=0.1)
                return True
            except queue.Full:
                continue
        return False

    def produce() -> None:
        try:
            for batch in source:
                if not put(batch if transform is None else transform(batch)):
                    return
        except BaseException as err:  # handed to the consumer, raised there
            put(err)
            return
        put(_DONE)

    worker = threading.Thread(target=produce, name="batch-prefetch", daemon=True)
    worker.start()
    try:
        while (item := ready.get()) is not _DONE:
            if isinstance(item, BaseException):
                raise item
            yield item
    finally:
        stop.set()
        worker.join()
