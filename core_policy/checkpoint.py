"""Checkpoint files of ``train()``: durable generations, safe reads, RNG streams and devices.

A checkpoint is written on whatever device a run trained on and may be resumed on another
(a GPU run resumed on a CPU node, a CPU smoke run continued on a GPU): it is always read onto
the CPU (``map_location="cpu"``), and whatever lives outside the model's own parameters (the
EMA shadow copies) is moved explicitly to the resuming run's device.

A save keeps two generations, ``latest.ckpt`` and ``previous.ckpt``: a disk or object store
that damages the newest file (a torn write, a flipped bit) must not cost the whole run. The new
file is written beside them, fsynced, its sha256 handed to the caller's ``record`` hook (the
run's journal, which then names every generation that can ever be the latest), and only then
moved into place: the old latest becomes the previous by a hard link (so a latest exists at
every instant), the new one replaces the latest, and the directory is fsynced so the renames
survive a power cut. Which generation is sound is decided by whoever holds those checksums
(``ablate.execution.journal.settle_generations``); ``train()`` reads ``latest.ckpt``.
"""

from __future__ import annotations

import hashlib
import os
import pickle
from collections.abc import Callable
from pathlib import Path
from typing import Any

import torch

CHECKPOINT_NAME = "latest.ckpt"
PREVIOUS_NAME = "previous.ckpt"  # the generation before the latest (see the module docstring)
# Called as record(epoch, sha256) once a new generation is durable, before it replaces the latest.
RecordHook = Callable[[int, str], None]
CPU_RNG_KEY = "torch_rng"  # the CPU generator's state (the key predates CUDA support)
CUDA_RNG_KEY = "cuda_rng"  # one state per visible CUDA device, when CUDA was used


class UnsafeCheckpointError(ValueError):
    """A checkpoint file that holds more than tensors, dicts, lists and numbers."""


def rng_state() -> dict[str, Any]:
    """The torch RNG streams a training step draws from (diffusion timesteps and noise).

    The CPU state always; on a GPU run also every CUDA device's, since the timesteps and noise
    of a CUDA batch come from the CUDA generator and an exact resume needs it. CUDA is only
    asked when this process has initialised it: a CPU run on a GPU machine must not create a
    CUDA context (memory on every visible GPU) just to save a state it never used.
    """
    state: dict[str, Any] = {CPU_RNG_KEY: torch.get_rng_state()}
    if torch.cuda.is_available() and torch.cuda.is_initialized():
        state[CUDA_RNG_KEY] = list(torch.cuda.get_rng_state_all())
    return state


def restore_rng_state(state: dict[str, Any]) -> None:
    """Set the RNG streams saved by :func:`rng_state`.

    CUDA states are restored for the devices this process sees (as many as both have); a
    checkpoint with CUDA states resumed where CUDA is unavailable restores the CPU stream only,
    and one from a CPU run leaves the CUDA generators as seeded (neither resume can be bitwise
    identical to an uninterrupted run on the other device anyway).
    """
    torch.set_rng_state(state[CPU_RNG_KEY])
    cuda = state.get(CUDA_RNG_KEY)
    if cuda and torch.cuda.is_available():
        for index in range(min(len(cuda), torch.cuda.device_count())):
            torch.cuda.set_rng_state(cuda[index], index)


def load_checkpoint_state(path: str | Path) -> dict[str, Any]:
    """Read a checkpoint onto the CPU with ``weights_only=True``: a work directory may be
    shared, and a full unpickle would run whatever code a crafted file names. Ours hold only
    tensors, dicts, lists, strings and numbers, so anything else is refused."""
    try:
        return torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as e:
        reason = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
        raise UnsafeCheckpointError(
            f"{path}: refused to load a checkpoint that is not plain tensors and numbers ({reason})"
        ) from None


def module_device(module: torch.nn.Module) -> torch.device:
    """Where a module's parameters live (the device a resumed run trains on)."""
    return next(module.parameters()).device


def file_sha256(path: Path, sync: bool = False) -> str:
    """The sha256 of ``path``; with ``sync``, fsync it in the same pass (just written)."""
    digest = hashlib.sha256()
    with path.open("rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            digest.update(block)
        if sync:
            os.fsync(f.fileno())
    return digest.hexdigest()


def sync_dir(directory: Path) -> None:
    """fsync a directory, so the renames in it are durable (a no-op where it cannot be opened)."""
    try:
        fd = os.open(directory, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def replace_durably(src: Path, dest: Path) -> None:
    """``os.replace`` whose result survives a crash: the directory entry is fsynced too."""
    os.replace(src, dest)
    sync_dir(dest.parent)


class Checkpointer:
    """Durable save/load of everything needed to continue bit-for-bit (``directory`` None: off)."""

    def __init__(self, directory: Path | None, record: RecordHook | None = None) -> None:
        self.path = None if directory is None else Path(directory) / CHECKPOINT_NAME
        self.record = record

    def save(self, epoch: int, state: dict[str, Any]) -> None:
        if self.path is None:
            return
        self.path.parent.mkdir(parents=True, exist_ok=True)
        tmp = self.path.with_suffix(".tmp")
        torch.save({"epoch": epoch, **rng_state(), **state}, tmp)
        digest = file_sha256(tmp, sync=True)
        if self.record is not None:
            self.record(epoch, digest)
        previous = self.path.with_name(PREVIOUS_NAME)
        if self.path.exists():
            link = previous.with_suffix(".link")
            link.unlink(missing_ok=True)
            try:
                os.link(self.path, link)
            except OSError:  # a file system without hard links: a copy keeps the generation
                link.write_bytes(self.path.read_bytes())
            os.replace(link, previous)
        replace_durably(tmp, self.path)

    def load(self) -> dict[str, Any] | None:
        if self.path is None or not self.path.exists():
            return None
        return load_checkpoint_state(self.path)
