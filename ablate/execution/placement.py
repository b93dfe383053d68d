"""Which run starts next and whether it fits: the driver's placement rules (pure).

The driver hands Ray only runs that can start at once, costliest first; see :func:`fits` and
:func:`launch_order` for why (both measured on the quickstart's 4 runs on 2 slots).
"""

from __future__ import annotations

from ablate.plan.runs import RunSpec


def expected_cost(run: RunSpec) -> float:
    """A relative training cost: parameters x epochs x tasks (a proxy, only ever compared)."""
    return float(max(run.params, 1)) * run.train.epochs * len(run.tasks)


def launch_order(todo: list[list[RunSpec]]) -> list[list[RunSpec]]:
    """Costliest runs first (stable otherwise): with runs of unequal length on a few slots,
    longest-first leaves the short runs to fill the gaps at the end instead of a long run
    starting last and running alone (measured: the quickstart's 4 runs on 2 slots)."""
    return sorted(todo, key=lambda group: -expected_cost(group[0]))


def needs(run: RunSpec) -> tuple[float, float]:
    return float(run.resources.cpus), float(run.resources.gpus)


def resources(cluster: dict[str, float]) -> tuple[float, float]:
    return float(cluster.get("CPU", 0.0)), float(cluster.get("GPU", 0.0))


def fits(
    need: tuple[float, float], busy: tuple[float, float], capacity: tuple[float, float]
) -> bool:
    """Whether a run needing (CPUs, GPUs) can start now beside what the study already holds.

    The driver hands Ray only runs that can start at once. Submitted early, they would wait in
    Ray's queue, which starts them in its own order when a slot frees, not costliest first
    (measured: the quickstart's longest run started last, behind a short one, and ran alone at
    the end). With nothing held, a run is always handed over, so Ray's own handling of a run
    larger than the cluster (waiting for an autoscaler) is unchanged.
    """
    if busy == (0.0, 0.0):
        return True
    return all(b + n <= c + 1e-9 for n, b, c in zip(need, busy, capacity, strict=True))
