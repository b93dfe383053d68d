"""How much of a variant's future supervision is real future: clipped-target fractions.

A future target t + k past its episode's end is clipped to the last frame, so an offset set
longer than the demos mostly teaches "where the episode ends". ``ablate plan SPEC --design``
prints, per variant, the fraction of (window, offset) targets that are clipped, from the demo
cache when it was built and otherwise from the benchmark's expert-length table: planning never
generates demos. The window layout is the sampler's own (core_policy.data.window_indices).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from ablate.spec.models import ResolvedVariant, StudySpec


@dataclass(frozen=True)
class Clipping:
    variant: str
    fraction: float | None  # in [0, 1]; None when the episode lengths are unknown
    offsets: tuple[int, ...]
    supervised: bool  # False when the variant trains no future head (trend off, lambda 0)
    source: str  # where the episode lengths came from

    def to_json(self) -> dict:
        return {
            "clipped_fraction": None if self.fraction is None else round(self.fraction, 4),
            "offsets": list(self.offsets),
            "future_supervised": self.supervised,
            "episode_lengths_from": self.source,
        }


def clipped_fractions(
    spec: StudySpec, variants: dict[str, ResolvedVariant], cache_dir: Path
) -> dict[str, Clipping]:
    """Per variant, the fraction of future targets its training windows clip (see module doc)."""
    from core_policy.data import clipped_fraction
    from core_policy.envs import get_benchmark

    bench = get_benchmark(spec.benchmark.name, **spec.benchmark.options)
    lengths = getattr(bench, "episode_lengths", None)  # optional for duck-typed adapters
    datasets = [list(spec.tasks)] if spec.training == "mixed" else [[t] for t in spec.tasks]
    lengths_of: dict[tuple[int, int], tuple[list[int], str] | None] = {}
    out: dict[str, Clipping] = {}
    for name, v in variants.items():
        key = (v.data.demos, v.data.seed)
        if key not in lengths_of:
            found = [lengths(d, *key, cache_dir) if lengths else None for d in datasets]
            read = [f for f in found if f is not None]
            lengths_of[key] = (
                None
                if len(read) < len(found)
                else ([n for f in read for n in f[0]], ", ".join(sorted({f[1] for f in read})))
            )
        trend, h = v.policy.trend, v.policy.horizon
        known = lengths_of[key]
        fraction = (
            None
            if known is None
            else clipped_fraction(
                known[0], h.n_obs, h.horizon, h.n_action, trend.offsets, v.train.anchor_stride
            )
        )
        out[name] = Clipping(
            name,
            fraction,
            tuple(trend.offsets),
            trend.enabled and trend.lambda_future > 0,
            "unknown (no demo cache, no expert-length table)" if known is None else known[1],
        )
    return out
