"""The seed level of the posterior simulation: how far a cell's mean over its seeds moves.

Per seed, a block effect common to every variant of that seed (it cancels in a paired Δ over
the same seeds) plus the variant's own interaction with it, each split into a part shared by a
policy's tasks (mixed training) and a part of the cell's own. The variances come from
:class:`ablate.report.seed_variance.SeedVariance` (with its uncertainty: drawn per replicate);
the split into block and interaction from :mod:`ablate.report.seed_blocks`.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from functools import cached_property

import numpy as np

from ablate.report.seed_variance import SeedVariance

Stream = Callable[..., np.random.Generator]  # names -> the generator of that quantity


class SeedNoise:
    """(reps,) seed noise per (label, task, seeds), each draw from its own named stream."""

    def __init__(self, seed_variance: SeedVariance, reps: int, n_tasks: int, stream: Stream):
        self.seed_variance, self.reps, self.n_tasks, self._stream = (
            seed_variance,
            reps,
            n_tasks,
            stream,
        )
        self._split_cache: dict[str, tuple[np.ndarray, ...]] = {}
        self._z_cache: dict[tuple[str, ...], np.ndarray] = {}

    @cached_property
    def _variance(self) -> tuple[np.ndarray, np.ndarray]:
        """(shared, task-specific) seed variance per replicate."""
        return self.seed_variance.draws(self.reps, self._stream("sigma"), self.n_tasks)

    def _split(self, label: str) -> tuple[np.ndarray, ...]:
        """(block shared, block task-specific, interaction shared, interaction task-specific)
        seed variance per replicate for ``label``: the block part is common to every variant
        of a seed, the interaction part its own."""
        if label not in self._split_cache:
            shared, specific = self._variance
            blocks = self.seed_variance.blocks
            own = blocks is not None and label in blocks.heterogeneous
            rng = self._stream("interaction", label) if own else self._stream("interaction")
            i_shared, i_specific = self.seed_variance.interaction_draws(
                self.reps, rng, self.n_tasks, label, (shared, specific)
            )
            self._split_cache[label] = (
                np.maximum(shared - i_shared, 0.0),
                np.maximum(specific - i_specific, 0.0),
                i_shared,
                i_specific,
            )
        return self._split_cache[label]

    def _z(self, *names: str) -> np.ndarray:
        """(reps,) standard normals of their own stream (a seed's block effect: the same for
        every label that asks)."""
        if names not in self._z_cache:
            self._z_cache[names] = self._stream(*names).standard_normal(self.reps)
        return self._z_cache[names]

    def shift(self, label: str, task: str, seeds: Sequence[int]) -> np.ndarray:
        """(reps,) seed noise of a cell's mean over the runs of ``seeds``."""
        b_shared, b_specific, i_shared, i_specific = self._split(label)
        total = np.zeros(self.reps)
        for seed in seeds:
            s = str(seed)
            total += np.sqrt(b_shared) * self._z("seed block", s)
            total += np.sqrt(b_specific) * self._z("seed block", task, s)
            total += np.sqrt(i_shared) * self._z("seed effect", label, s)
            total += np.sqrt(i_specific) * self._z("seed effect", label, task, s)
        return total / len(seeds)
