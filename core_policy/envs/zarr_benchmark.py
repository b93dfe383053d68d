"""A dataset-only benchmark: an existing DP3-layout zarr (RoboTwin 2.0, LIBERO, ... converted).

There is no simulator, so make_evaluator returns None and studies train without success metrics
(or evaluate elsewhere). Tasks come from attrs["tasks"] (a single-task zarr without it is named by
the `task` option or the file name). Asking for fewer demos or fewer tasks than the file holds
writes a subset (the first n_demos episodes of each task, as DP3 takes the first N) into the cache;
asking for all of it returns the file itself.
"""

from __future__ import annotations

from collections.abc import Sequence
from functools import cached_property
from pathlib import Path
from typing import Any

import numpy as np
import zarr

from core_policy.envs.base import Benchmark, DatasetRef
from core_policy.envs.replay_mmap import use_map_dir
from core_policy.envs.replay_zarr import (
    DATA_KEYS,
    Episode,
    array_checksum,
    build_cached,
    check_layout,
    content_checksums,
    digest_of,
    open_arrays,
)


class DatasetChangedError(ValueError):
    """A zarr whose bytes no longer match the checksums recorded in it: its ``digest``
    attribute names data it no longer holds, so no run key may be derived from it."""


class ZarrBenchmark(Benchmark):
    name = "zarr"

    def __init__(
        self,
        path: str | Path,
        categories: dict[str, str] | None = None,
        task: str | None = None,
    ) -> None:
        self.path = Path(path)
        if not self.path.exists():
            raise FileNotFoundError(f"zarr benchmark: no dataset at {self.path}")
        root = zarr.open_group(str(self.path), mode="r")
        self._attrs: dict[str, Any] = dict(root.attrs)
        self._tasks = list(self._attrs.get("tasks") or [task or self.path.stem.split(".")[0]])
        for key in ("state", "action", "ee_pose", "point_cloud"):
            if "data" not in root or key not in root["data"]:
                raise ValueError(
                    f"{self.path}: missing data/{key}. The DP3 layout needs point_cloud, state, "
                    "action and, for the trend targets, ee_pose (T, 2, 4): per gripper slot tcp "
                    "xyz + gripper scalar (single arm: duplicate it)."
                )
        self._state_dim = int(root["data"]["state"].shape[1])
        self._action_dim = int(root["data"]["action"].shape[1])
        unknown = set(categories or {}) - set(self._tasks)
        if unknown:
            raise ValueError(f"categories name unknown tasks {sorted(unknown)}; has {self._tasks}")
        self._categories = {t: (categories or {}).get(t, "all") for t in self._tasks}
        self.source_digest  # noqa: B018 -- an edited file is refused here, while a spec loads

    def tasks(self) -> list[str]:
        return list(self._tasks)

    def categories(self) -> dict[str, str]:
        return dict(self._categories)

    @property
    def state_dim(self) -> int:
        return self._state_dim

    @property
    def action_dim(self) -> int:
        return self._action_dim

    @cached_property
    def _arrays(self) -> dict[str, Any]:
        """Meta arrays in memory, data arrays lazy (a paper-scale file is never read whole)."""
        arrays = open_arrays(self.path)
        problem = check_layout(arrays, len(self._tasks))
        if problem:
            raise ValueError(f"{self.path}: {problem}")
        if "meta/episode_task" not in arrays:
            arrays["meta/episode_task"] = np.zeros(len(arrays["meta/episode_ends"]), np.int64)
        return arrays

    @cached_property
    def source_digest(self) -> str:
        """What names the file's data in run keys: its ``digest`` attribute while the checksums
        recorded beside it cover every array and match the bytes on disk now (a file written by
        replay_zarr.write_replay keeps the keys it always had), else a hash of its content.

        Why checked: a digest attribute is a claim the file makes about itself; data edited in
        place without touching it would train under the old data's run keys (results cached,
        copied or compared as if the data had not changed). The content hash is remembered per
        version of the files (replay_zarr.content_checksums), so this re-reads them only after
        they changed. Raises DatasetChangedError when recorded checksums disagree."""
        content = content_checksums(self.path)
        recorded = self._attrs.get("checksums") or {}
        changed = sorted(n for n in content if n in recorded and recorded[n] != content[n])
        if changed:
            raise DatasetChangedError(
                f"{self.path}: {', '.join(changed)} no longer match the checksums recorded in "
                "the dataset's attributes (edited or damaged after it was written), so its "
                "'digest' attribute no longer names this data. Rewrite the file "
                "(core_policy.envs.replay_zarr.write_replay), or delete its 'digest' and "
                "'checksums' attributes to key its runs by its content."
            )
        if self._attrs.get("digest") and set(content) <= set(recorded):
            return str(self._attrs["digest"])
        if "meta/episode_task" not in content:  # the implied one (_arrays): all task 0
            content["meta/episode_task"] = array_checksum(self._arrays["meta/episode_task"])
        return digest_of(content)

    def _episodes_per_task(self) -> dict[str, list[int]]:
        task_of = self._arrays["meta/episode_task"]
        return {
            t: [int(e) for e in np.flatnonzero(task_of == i)] for i, t in enumerate(self._tasks)
        }

    def _is_whole(self, names: list[str], n_demos: int) -> bool:
        per_task = self._episodes_per_task()
        return names == self._tasks and all(len(per_task[t]) == n_demos for t in names)

    def dataset_digest(self, tasks: str | Sequence[str], n_demos: int, seed: int = 0) -> str:
        """Digest of the data make_dataset returns; the seed does not select episodes."""
        names = self.check_tasks(tasks)
        if self._is_whole(names, n_demos):
            return self.source_digest
        return digest_of({"source": self.source_digest, "tasks": names, "n_demos": n_demos})

    def episode_lengths(
        self, tasks: str | Sequence[str], n_demos: int, seed: int, cache_dir: str | Path
    ) -> tuple[list[int], str] | None:
        """The first n_demos episodes of each task, read from the file's meta arrays only."""
        import zarr

        names = self.check_tasks(tasks)
        meta = zarr.open_group(str(self.path), mode="r")["meta"]
        ends = np.asarray(meta["episode_ends"][...])
        lengths = np.diff(ends, prepend=0)
        task_of = (
            np.asarray(meta["episode_task"][...]) if "episode_task" in meta else np.zeros_like(ends)
        )
        chosen = [int(n) for t in names for n in lengths[task_of == self._tasks.index(t)][:n_demos]]
        return chosen, str(self.path)

    def make_dataset(
        self,
        tasks: str | Sequence[str],
        n_demos: int,
        seed: int,
        cache_dir: str | Path,
        progress: bool = True,
    ) -> DatasetRef:
        names = self.check_tasks(tasks)
        per_task = self._episodes_per_task()
        short = {t: len(per_task[t]) for t in names if len(per_task[t]) < n_demos}
        if n_demos < 1 or short:
            raise ValueError(f"{self.path}: asked for {n_demos} demos per task, available {short}")
        digest = self.dataset_digest(names, n_demos, seed)
        if self._is_whole(names, n_demos):
            use_map_dir(self.path, cache_dir)  # its memory maps go to the demo cache, not beside
            return DatasetRef(path=self.path, digest=digest)
        path = Path(cache_dir) / f"zarr-{digest[:16]}.zarr"

        def build() -> tuple[list[Episode], list[str], dict[str, Any]]:
            a = self._arrays
            ends = a["meta/episode_ends"]
            starts = np.concatenate([[0], ends[:-1]])
            episodes = [
                Episode(
                    *(np.asarray(a[f"data/{k}"][starts[e] : ends[e]]) for k in DATA_KEYS),
                    task_index=new_index,
                )
                for new_index, t in enumerate(names)
                for e in per_task[t][:n_demos]
            ]
            attrs = {"benchmark": self.name, "source": str(self.path), "n_demos": n_demos}
            return episodes, names, attrs

        return DatasetRef(path=build_cached(path, digest, build), digest=digest)
