"""How long a study kept the machine busy: the union of its runs' active spans.

The invocations' own wall time (``study/wall_s``) misses a driver that stopped before anyone
took it over, and it counts a driver waiting with nothing to train. The runs' metric points
say when each run was actually training, wherever and however often it was stopped: a run
logs every epoch, so its points fall in one cluster per attempt, split by the gaps where it was
stopped. Each cluster is moved back to cover the attempt's time before its first point, so the
spans of a run add up to its own seconds; the union of every run's spans is the time at least
one of the study's runs was running. Divided into the runs' summed seconds it gives how many
ran at a time on average.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence

Span = tuple[float, float]  # unix seconds, start <= end
SPLIT_MIN_S = 300.0  # a gap between two points shorter than this is never a stop


def active_spans(
    timestamps_ms: Iterable[int], attempt_s: Sequence[float], run_s: float | None = None
) -> list[Span]:
    """A run's active spans from its metric timestamps and its attempts' seconds.

    The points split at the ``len(attempt_s) - 1`` largest gaps (those over
    :data:`SPLIT_MIN_S`); when that gives one cluster per attempt, each cluster ends where it
    ends and lasts its attempt's seconds (at least the cluster's own span); otherwise the
    seconds the clusters do not cover (``run_s`` or the attempts' sum) are shared among them.
    """
    points = sorted({t / 1000.0 for t in timestamps_ms})
    if not points:
        return []
    gaps = sorted(((points[i + 1] - points[i], i) for i in range(len(points) - 1)), reverse=True)
    cuts = sorted(i for gap, i in gaps[: max(0, len(attempt_s) - 1)] if gap > SPLIT_MIN_S)
    clusters, start = [], 0
    for i in [*cuts, len(points) - 1]:
        clusters.append((points[start], points[i]))
        start = i + 1
    if len(clusters) == len(attempt_s):
        return [(min(a, b - s), b) for (a, b), s in zip(clusters, attempt_s, strict=True)]
    total = run_s if run_s is not None else sum(attempt_s)
    lead = max(0.0, total - sum(b - a for a, b in clusters)) / len(clusters)
    return [(a - lead, b) for a, b in clusters]


def union_seconds(spans: Iterable[Span]) -> float:
    """The length of the union of ``spans``."""
    total, end = 0.0, float("-inf")
    for a, b in sorted(spans):
        if b <= end:
            continue
        total += b - max(a, end)
        end = b
    return total
