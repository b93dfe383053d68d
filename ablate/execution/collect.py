"""``ablate gc``: remove what finished studies no longer need, and say what that freed.

A work directory grows with every study: a run directory per run key (``runs/<key>``: the
checkpoint and journal a resume needs, often hundreds of MB), the leftovers of attempts that
were killed (temporary checkpoint and download files, ``ablate-run-*`` scratch of object-storage
attempts, partial demo caches) and the uncompressed memory maps of replay arrays (GBs at paper
scale), which a rebuilt demo cache leaves behind. Nothing else ever deletes them.

What is removed, and why that is safe:

- a run directory only when its run is FINISHED in the tracking store and the checkpoint in it
  is there too, byte for byte (same size and sha256 as an artifact of a FINISHED run with that
  key): the store then holds everything the directory did. Never while any run with that key is
  RUNNING (in any study), nor while its lease is held (a worker trains it), nor without a local
  checkpoint to compare;
- temporary files (``*.tmp``, ``*.part``) in the other run directories, only when their run is
  not RUNNING and their lease is free; ``ablate-run-*`` scratch of this machine's temporary
  directory, only when its journal names a run the store knows and none with that key runs;
- demo-cache leftovers and stale replay maps, as core_policy decides them
  (``replay_zarr.build_leftovers``, ``replay_mmap.stale_maps``: a map is removed under its lock).

Object storage (``--storage s3://...``) is not collected here: only local run state.
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager, suppress
from dataclasses import dataclass, field
from pathlib import Path

from filelock import FileLock, Timeout

from ablate.execution.journal import Journal
from ablate.execution.run_state import CHECKPOINT, JOURNAL, node_cache
from ablate.storage import is_local
from ablate.tracking.results import UnknownStudyError, list_studies
from ablate.tracking.run_index import IndexedRun, runs_by_key, stored_copy_of
from ablate.tracking.studies import resolve_study
from ablate.workdir import Workdir
from core_policy.envs import replay_mmap
from core_policy.envs.private_cache import user_cache_dir
from core_policy.envs.replay_zarr import build_leftovers, tree_bytes

LEASE = ".lock"  # a run directory's lease file (ablate.execution.lease.hold_run, local storage)
SCRATCH_PREFIX = "ablate-run-"  # ablate.execution.run_state.open_run_state's scratch folders
TEMP_SUFFIXES = (".tmp", ".part")  # a checkpoint or journal rewrite, a download, cut short


@dataclass(frozen=True)
class Item:
    """One thing gc removed (or, with --dry-run, would remove)."""

    path: str
    bytes: int
    why: str


@dataclass
class GcResult:
    freed: list[Item] = field(default_factory=list)
    kept: list[Item] = field(default_factory=list)  # run directories left, and why
    dry_run: bool = False

    @property
    def total(self) -> int:
        return sum(i.bytes for i in self.freed)


def collect(workdir: Workdir, study_or_spec: str | None = None, dry_run: bool = False) -> GcResult:
    """Remove (or with ``dry_run`` only list) what no run needs any more; see the module
    docstring. ``study_or_spec`` limits run state to one study's run keys; caches are swept
    whatever it names (they belong to no study)."""
    result = GcResult(dry_run=dry_run)
    runs = runs_by_key(workdir.tracking_uri) if workdir.store_exists else {}
    keys = None if study_or_spec is None else _study_keys(workdir, study_or_spec, runs)
    if is_local(workdir.storage):
        for run_dir in sorted(p for p in (Path(workdir.storage) / "runs").glob("*") if p.is_dir()):
            if keys is None or run_dir.name in keys:
                _run_dir(run_dir, runs.get(run_dir.name, []), workdir, result)
    else:
        result.kept.append(Item(workdir.storage, 0, "object storage is not collected by gc"))
    _scratch(runs, keys, result)
    for data in dict.fromkeys([workdir.data_dir, node_cache(workdir.data_dir)]):
        for path, why in build_leftovers(data):
            _remove(path, why, result)
    for folder in _map_folders(workdir):  # removed under each map's lock, by core_policy
        stale = replay_mmap.stale_maps(folder, remove=not dry_run)
        result.freed += [Item(str(p), n, why) for p, n, why in stale]
    result.freed += [Item(str(p), n, why) for p, n, why in replay_mmap.legacy_maps(not dry_run)]
    return result


# ---------------------------------------------------------------- which runs
def _study_keys(
    workdir: Workdir, study_or_spec: str, runs: dict[str, list[IndexedRun]]
) -> set[str]:
    """The run keys the study's runs carry (a spec names its study; a copied "cached" run
    carries its source's key, so the source's run directory counts as the study's too)."""
    name, _ = resolve_study(study_or_spec, workdir.tracking_uri)
    keys = {k for k, rs in runs.items() for r in rs if r.study == name}
    if not keys:
        found = list_studies(workdir.tracking_uri) if workdir.store_exists else []
        raise UnknownStudyError(name, found)
    return keys


# ---------------------------------------------------------------- run directories
@contextmanager
def _lease(run_dir: Path) -> Iterator[bool]:
    """Hold the run's lease while gc touches its directory; False when a worker holds it."""
    lock = FileLock(run_dir / LEASE, timeout=0)
    try:
        lock.acquire()
    except Timeout:
        yield False
        return
    try:
        yield True
    finally:
        lock.release()


def _run_dir(run_dir: Path, runs: list[IndexedRun], workdir: Workdir, result: GcResult) -> None:
    if any(r.status == "RUNNING" for r in runs):
        result.kept.append(Item(str(run_dir), 0, "its run is RUNNING"))
        return
    with _lease(run_dir) as free:
        if not free:
            result.kept.append(Item(str(run_dir), 0, "its lease is held (a worker trains it)"))
            return
        verified = _verified_in_store(run_dir / CHECKPOINT, runs, workdir)
        if verified is None:
            result.kept.append(Item(str(run_dir), 0, _why_kept(run_dir, runs)))
            for temp in sorted(p for p in run_dir.iterdir() if p.suffix in TEMP_SUFFIXES):
                _remove(temp, "temporary file of a dead attempt", result)
            return
        size = tree_bytes(run_dir)
        if not result.dry_run:
            for child in run_dir.iterdir():  # the lease file last, after the lock is released
                if child.name != LEASE:
                    shutil.rmtree(child) if child.is_dir() else child.unlink()
    if not result.dry_run:
        shutil.rmtree(run_dir, ignore_errors=True)
    result.freed.append(Item(str(run_dir), size, f"checkpoint verified in MLflow ({verified})"))


def _why_kept(run_dir: Path, runs: list[IndexedRun]) -> str:
    if not runs:
        return "no run in the tracking store has this key"
    if not any(r.status == "FINISHED" for r in runs):
        return f"not finished ({runs[-1].status}): a resume needs it"
    local = run_dir / CHECKPOINT
    if not local.is_file():
        return "no checkpoint here to compare with MLflow's"
    recorded = {e.get("sha256") for e in Journal(run_dir / JOURNAL).checkpoints()}
    if recorded and _sha256(local) not in recorded:
        return (
            "its checkpoint is damaged (its sha256 is none its journal recorded): kept for "
            "inspection; the copy in MLflow is the run's checkpoint"
        )
    return "FINISHED, but MLflow holds no identical copy of its checkpoint"


def _verified_in_store(local: Path, runs: list[IndexedRun], workdir: Workdir) -> str | None:
    """Which FINISHED run holds ``local`` as a checkpoint artifact (same size and sha256)."""
    if not local.is_file():
        return None
    return stored_copy_of(workdir.tracking_uri, runs, local, _sha256)


def _sha256(path: Path) -> str:
    from core_policy.checkpoint import file_sha256  # the checksum the journal records (torch)

    return file_sha256(path)


# ---------------------------------------------------------------- scratch and caches
def _scratch(runs: dict[str, list[IndexedRun]], keys: set[str] | None, result: GcResult) -> None:
    """This machine's ``ablate-run-*`` folders whose run the store knows and nothing runs."""
    for folder in sorted(Path(tempfile.gettempdir()).glob(f"{SCRATCH_PREFIX}*")):
        if folder.is_symlink() or not folder.is_dir() or folder.stat().st_uid != os.getuid():
            continue
        key = _journal_key(folder / JOURNAL)
        if key is None or key not in runs or (keys is not None and key not in keys):
            continue
        if not any(r.status == "RUNNING" for r in runs[key]):
            _remove(folder, f"scratch of a dead attempt of run {key}", result)


def _journal_key(journal: Path) -> str | None:
    try:
        lines = journal.read_text().splitlines()
    except OSError:
        return None
    for line in lines:
        try:
            key = json.loads(line).get("run_key")
        except (ValueError, AttributeError):
            continue
        if isinstance(key, str):
            return key
    return None


def _map_folders(workdir: Workdir) -> list[Path]:
    """Every ``<dataset>.mmap/`` folder of the work directory's demo caches and this user's."""
    roots = [workdir.data_dir, node_cache(workdir.data_dir)]
    with suppress(OSError):
        roots.append(user_cache_dir("mmap"))
    folders = [f for root in dict.fromkeys(roots) for f in root.glob(f"*{replay_mmap.MAP_SUFFIX}")]
    return sorted(f for f in folders if f.is_dir() and not f.is_symlink())


def _remove(path: Path, why: str, result: GcResult) -> None:
    try:
        size = tree_bytes(path)
    except FileNotFoundError:
        return
    if not result.dry_run:
        shutil.rmtree(path, ignore_errors=True) if path.is_dir() else path.unlink(missing_ok=True)
    result.freed.append(Item(str(path), size, why))
