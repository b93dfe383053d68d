"""The prefetching data path gives the step exactly the batches of the plain path.

Batches prepared ahead by a thread (core_policy.data.iterate_batches) must be the same tensors,
in the same order, as ``WindowSampler.iterate`` gives for the same (seed, epoch) generator, and
a run trained with prefetching must log the same losses, bit for bit, as one trained without:
that is what keeps run keys and exact resume meaningful. Also: errors in the thread surface in
the loop, closing the iterator stops the thread, and a CUDA run pins its batches.
"""

from __future__ import annotations

import itertools
import threading
from pathlib import Path

import numpy as np
import pytest
import torch

from core_policy import data as D
from core_policy.config import TrainConfig
from core_policy.data import ReplayBuffer, iterate_batches
from core_policy.train import build_sampler, default_prefetch, train

from .conftest import tiny_config

pytestmark = pytest.mark.fast

TC = TrainConfig(epochs=2, batch_size=8, warmup_steps=2, seed=3)


def _flat(batch: D.Batch) -> list[torch.Tensor]:
    return [*batch["obs"].values(), batch["action"], batch["future"]]


def _sampler(path: Path) -> D.WindowSampler:
    return build_sampler(tiny_config(), TC, ReplayBuffer.load(path))


def _prefetch_threads() -> list[threading.Thread]:
    return [t for t in threading.enumerate() if t.name == "batch-prefetch"]


@pytest.mark.parametrize("prefetch", [1, 3])
def test_prefetched_batches_equal_the_plain_paths(synthetic_zarr: Path, prefetch: int) -> None:
    sampler = _sampler(synthetic_zarr)
    old = list(sampler.iterate(8, np.random.default_rng([3, 1])))
    plain = list(iterate_batches(sampler, 8, np.random.default_rng([3, 1])))
    ahead = list(iterate_batches(sampler, 8, np.random.default_rng([3, 1]), prefetch=prefetch))
    assert len(old) == len(plain) == len(ahead) == -(-len(sampler) // 8) > 5
    for a, b, c in zip(old, plain, ahead, strict=True):
        for x, y, z in zip(_flat(a), _flat(b), _flat(c), strict=True):
            assert torch.equal(x, y) and torch.equal(x, z) and x.dtype == z.dtype
    assert not _prefetch_threads()


def test_training_with_prefetch_logs_the_same_losses(synthetic_zarr: Path) -> None:
    """Loss after every epoch (all its steps) with and without prefetching, bit for bit."""
    logged: dict[int, list[tuple[int, float]]] = {0: [], 2: []}
    cfg = TC.model_copy(update={"batch_size": 16})
    for prefetch, out in logged.items():
        result = train(
            tiny_config(), cfg, synthetic_zarr, prefetch=prefetch,
            log=lambda m, e, out=out: out.append((e, m["loss"])),
        )  # fmt: skip
        with torch.no_grad():
            out.append((-1, float(sum(p.sum() for p in result.policy.parameters()))))
    assert logged[0] == logged[2] and len(logged[0]) == 3


def test_an_error_in_the_thread_is_raised_in_the_loop(synthetic_zarr: Path, monkeypatch) -> None:
    sampler = _sampler(synthetic_zarr)
    calls = itertools.count()
    batch = sampler.batch

    def failing(rows: np.ndarray) -> D.Batch:
        if next(calls) == 2:
            raise OSError("replay file vanished")
        return batch(rows)

    monkeypatch.setattr(sampler, "batch", failing)
    got = []
    with pytest.raises(OSError, match="replay file vanished"):
        for b in iterate_batches(sampler, 8, np.random.default_rng(0), prefetch=2):
            got.append(b)
    assert len(got) == 2
    assert not _prefetch_threads()


def test_closing_early_stops_the_thread(synthetic_zarr: Path) -> None:
    it = iterate_batches(_sampler(synthetic_zarr), 4, np.random.default_rng(0), prefetch=1)
    next(it)
    assert len(_prefetch_threads()) == 1
    it.close()  # what train() does when a step raises mid-epoch
    assert not _prefetch_threads()


def test_cuda_batches_are_pinned(synthetic_zarr: Path, monkeypatch) -> None:
    """Pinning needs CUDA; a stand-in records which tensors were pinned, and where."""
    pinned: list[str] = []

    def fake_pin(self: torch.Tensor) -> torch.Tensor:
        pinned.append(threading.current_thread().name)
        return self.clone()

    monkeypatch.setattr(torch.Tensor, "pin_memory", fake_pin)
    sampler = _sampler(synthetic_zarr)
    rng = np.random.default_rng(0)
    first = next(iter(sampler.iterate(8, np.random.default_rng(0))))
    it = iterate_batches(sampler, 8, rng, prefetch=2, pin_memory=True)
    got = next(it)
    it.close()
    assert all(torch.equal(a, b) for a, b in zip(_flat(first), _flat(got), strict=True))
    assert len(pinned) >= 5 and set(pinned) == {"batch-prefetch"}  # off the step's thread
    pinned.clear()
    next(iterate_batches(sampler, 8, np.random.default_rng(0), pin_memory=True))
    assert len(pinned) == 5  # the plain path pins too, inline


def test_default_prefetch_by_device() -> None:
    assert default_prefetch("cpu") == 0
    assert default_prefetch("cuda") == default_prefetch("cuda:1") == 2
