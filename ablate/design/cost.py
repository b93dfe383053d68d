"""What a study costs before it trains: wall and CPU time here and on N nodes like this one.

Pure arithmetic over a workload (:class:`RunWork` per planned run) and measured throughput
(:class:`Rates`), so that it can be tested without timing anything. Where the workload and the
rates come from (the plan, episode lengths, finished runs' logged times, a short calibration)
is :mod:`ablate.design.throughput`. The model, part by part:

- training: a run's optimizer steps (epochs x batches of its windows) x the seconds per step of
  its model shape. Rates are kept in thread-seconds and divided by the run's threads (torch
  uses ``int(resources.cpus)``; a 2-thread step takes ~half the time of a 1-thread one here);
- evaluation: evaluations x tasks x eval seeds x ceil(episodes / n) lockstep batches of
  n = min(n_envs, episodes) environments, each ceil(max_steps / n_action) replanning cycles;
  a cycle is one batched policy call plus n x n_action environment steps
  (core_policy.evaluate). Counted as "slot-cycles" (cycles x n) at a per-slot rate, so that a
  design with more episodes reuses the rate;
- runs whose key is FINISHED in the work directory cost nothing; runs sharing a key train once;
- wall time: each node holds floor(cores / cpus) runs at once (the driver's ``fits``), runs
  start costliest first (the driver's launch order) and every slot takes the next waiting run
  when it frees: list scheduling, whose makespan is the estimate;
- CPU time: the sum over runs of their seconds x the CPUs they hold.

Not counted: building demos (once per dataset and node, before its runs start), Ray start-up
and the driver's MLflow writes, and the ~2% two runs lose to each other on shared cores.
"""

from __future__ import annotations

import heapq
import math
from dataclasses import dataclass, field, replace
from typing import Any

from ablate.design.power import Z_80, Z_95, Assumptions, Design, delta_sd


@dataclass(frozen=True)
class RunWork:
    """One planned run as the estimator sees it: what it computes, not what it means."""

    run_key: str
    slot: str  # variant/task: the runs of one cell over seeds (more seeds clone its first)
    shape: str  # training shape key (policy + batch): rates are per shape
    eval_shape: str  # evaluation shape key (policy, batch of envs, benchmark)
    cpus: float
    threads: int
    train_steps: int
    eval_units: int  # evaluations x tasks x eval seeds
    episodes: int  # per eval seed and task
    n_envs: int
    cycles_per_batch: int  # ceil(max_steps / n_action): replanning cycles of one batch
    cached: bool = False

    @property
    def batch(self) -> int:
        return max(1, min(self.n_envs, self.episodes))

    @property
    def slot_cycles(self) -> int:
        """Upper bound (episodes that never succeed run to max_steps) of env-slot cycles."""
        batches = math.ceil(self.episodes / self.batch)
        return self.eval_units * batches * self.cycles_per_batch * self.batch


@dataclass
class Rates:
    """Throughput on this machine: thread-seconds per optimizer step of a training shape, and
    seconds per env-slot cycle of an evaluation shape, each with where it came from."""

    train: dict[str, float] = field(default_factory=dict)
    eval: dict[str, float] = field(default_factory=dict)
    sources: dict[str, str] = field(default_factory=dict)  # shape -> "measured" | "calibrated"


@dataclass(frozen=True)
class Cluster:
    """Nodes of one kind: this machine's cores, ``nodes`` times."""

    cores: int
    nodes: int = 1

    def slots(self, cpus: float) -> int:
        """Runs one node holds at once (at least one: a lone run is always handed to Ray)."""
        return self.nodes * max(1, math.floor(self.cores / max(cpus, 1e-9) + 1e-9))


@dataclass(frozen=True)
class Estimate:
    """Seconds of one design on one cluster; None where some shape has no rate."""

    runs: int  # runs to train (distinct keys not finished)
    cached: int  # planned runs answered from the work directory
    slots: int
    wall_s: float | None
    cpu_s: float | None
    train_s: float | None  # summed over runs (run seconds, not CPU seconds)
    eval_s: float | None
    missing: tuple[str, ...] = ()  # shapes without a rate

    def to_json(self) -> dict[str, Any]:
        r = _round1
        return {
            "runs_to_train": self.runs,
            "cached_runs": self.cached,
            "slots": self.slots,
            "wall_s": r(self.wall_s),
            "cpu_s": r(self.cpu_s),
            "train_s": r(self.train_s),
            "eval_s": r(self.eval_s),
        }


def _round1(x: float | None) -> float | None:
    return None if x is None else round(x, 1)


def run_seconds(w: RunWork, rates: Rates) -> tuple[float, float] | None:
    """(training, evaluation) seconds of one run, None without rates for its shapes."""
    if w.shape not in rates.train or (w.slot_cycles and w.eval_shape not in rates.eval):
        return None
    train = w.train_steps * rates.train[w.shape] / max(1, w.threads)
    return train, w.slot_cycles * rates.eval.get(w.eval_shape, 0.0)


def makespan(durations: list[float], slots: int) -> float:
    """List scheduling, longest first: each free slot takes the next run."""
    free = [0.0] * max(1, slots)
    for d in sorted(durations, reverse=True):
        heapq.heappush(free, heapq.heappop(free) + d)
    return max(free)


def estimate(works: list[RunWork], rates: Rates, cluster: Cluster) -> Estimate:
    """The design's cost on ``cluster`` (see the module docstring for the model)."""
    todo: dict[str, RunWork] = {}
    for w in works:
        if not w.cached:
            todo.setdefault(w.run_key, w)
    cached = sum(w.cached for w in works)
    cpus = max((w.cpus for w in todo.values()), default=1.0)
    slots = cluster.slots(cpus)
    seconds = {k: run_seconds(w, rates) for k, w in todo.items()}
    missing = tuple(sorted({todo[k].shape for k, s in seconds.items() if s is None}))
    if missing:
        return Estimate(len(todo), cached, slots, None, None, None, None, missing)
    parts = [s for s in seconds.values() if s is not None]
    durations = [t + e for t, e in parts]
    return Estimate(
        runs=len(todo),
        cached=cached,
        slots=slots,
        wall_s=makespan(durations, slots) if durations else 0.0,
        cpu_s=sum(d * todo[k].cpus for k, d in zip(seconds, durations, strict=True)),
        train_s=sum(t for t, _ in parts),
        eval_s=sum(e for _, e in parts),
    )


def with_seeds(works: list[RunWork], seeds: int) -> list[RunWork]:
    """The workload with ``seeds`` training seeds per cell: the first ones as planned (cached
    where they are), new seeds cloned from the cell's first run under fresh keys (runs that
    share a config share the clone's key too, as they would share its real key)."""
    cells: dict[str, list[RunWork]] = {}
    for w in works:
        cells.setdefault(w.slot, []).append(w)
    out: list[RunWork] = []
    for runs in cells.values():
        out += runs[:seeds]
        first = runs[0]
        out += [
            replace(first, run_key=f"{first.run_key}#seed{i}", cached=False)
            for i in range(len(runs), seeds)
        ]
    return out


def with_episodes(works: list[RunWork], episodes: int) -> list[RunWork]:
    """The workload with ``episodes`` per eval seed: the protocol is part of every run key, so
    nothing is cached any more (rates stay those of the planned batch of envs)."""
    return [
        replace(w, run_key=f"{w.run_key}#ep{episodes}", episodes=episodes, cached=False)
        for w in works
    ]


def min_detectable_pp(design: Design, a: Assumptions) -> float:
    return 100 * (Z_95 + Z_80) * delta_sd(design, a)


def smallest(design: Design, a: Assumptions, effect_pp: float, what: str, limit: int) -> int | None:
    """The smallest number of ``what`` ("seeds" or "episodes", per task and evaluation) at
    which the design resolves ``effect_pp`` at 80% power, the rest as declared; None when even
    ``limit`` does not (in mixed training the seed level bounds what episodes can do)."""

    def resolves(n: int) -> bool:
        changed = replace(design, seeds=n) if what == "seeds" else replace(design, episodes=n)
        return min_detectable_pp(changed, a) <= effect_pp

    if not resolves(limit):
        return None
    low, high = 1, limit  # the MDE falls with either: bisect
    while low < high:
        mid = (low + high) // 2
        low, high = (low, mid) if resolves(mid) else (mid + 1, high)
    return low


def hours(seconds: float | None) -> str:
    """~N min below 1.5 h, ~X.Y h below 10 h, ~N h beyond."""
    if seconds is None:
        return "unknown"
    if seconds < 5400:
        return f"~{max(1, round(seconds / 60))} min"
    return f"~{seconds / 3600:.1f} h" if seconds < 36000 else f"~{round(seconds / 3600)} h"


@dataclass(frozen=True)
class DesignCost:
    """One design (as planned, or the smallest that resolves an effect) here and on nodes."""

    seeds: int
    episodes: int  # per task and evaluation
    here: Estimate
    on_nodes: Estimate | None = None

    def to_json(self) -> dict[str, Any]:
        return {
            "seeds": self.seeds,
            "episodes": self.episodes,
            "wall_s": self.here.to_json()["wall_s"],
            "cpu_s": self.here.to_json()["cpu_s"],
            "wall_s_on_nodes": None if self.on_nodes is None else self.on_nodes.to_json()["wall_s"],
        }

    def when(self, nodes: int | None) -> str:
        out = f"{hours(self.here.wall_s)} here"
        if self.on_nodes is not None:
            out += f", {hours(self.on_nodes.wall_s)} on {nodes} nodes"
        return out


@dataclass
class CostReport:
    """The estimate ``ablate plan --design`` prints: this design, and with ``--effect`` the
    smallest designs (more seeds, or more episodes) that resolve it at 80% power."""

    study: str
    cores: int
    nodes: int | None
    design: Design
    current: DesignCost | None  # None: the workload is unknown (no episode lengths)
    throughput: str  # where the rates came from, in words
    unknown: str = ""  # why there is no estimate, when there is none
    effect_pp: float | None = None
    by_seeds: DesignCost | None = None
    by_episodes: DesignCost | None = None
    seed_floor_pp: float | None = None  # MDE with unlimited episodes at the current seeds
    seeds_independent: int | None = None  # the seeds the effect needs assuming independence
    blocked: bool = False  # the smallest designs assume seeds as blocks

    def to_json(self) -> dict[str, Any]:
        here = self.current.here if self.current else None
        out: dict[str, Any] = {
            "estimated_wall_s": None if here is None else here.to_json()["wall_s"],
            "estimated_cpu_s": None if here is None else here.to_json()["cpu_s"],
            "cost": {
                "cores": self.cores,
                "nodes": self.nodes,
                "here": None if here is None else here.to_json(),
                "on_nodes": None
                if self.current is None or self.current.on_nodes is None
                else self.current.on_nodes.to_json(),
                "throughput": self.throughput,
                "unknown": self.unknown or None,
            },
        }
        if self.nodes is not None:
            on = self.current.on_nodes if self.current else None
            out["estimated_wall_s_on_nodes"] = None if on is None else on.to_json()["wall_s"]
        if self.effect_pp is not None:
            out["smallest_designs"] = {
                "effect_pp": self.effect_pp,
                "seeds": None if self.by_seeds is None else self.by_seeds.to_json(),
                "episodes": None if self.by_episodes is None else self.by_episodes.to_json(),
                "seed_floor_pp": None
                if self.seed_floor_pp is None
                else round(self.seed_floor_pp, 3),
                "seeds_as_blocks": self.blocked,
                "seeds_independent": self.seeds_independent,
            }
        return out

    def lines(self) -> list[str]:
        if self.current is None or self.current.here.wall_s is None:
            out = [f"estimated cost of study {self.study}: unknown ({self.unknown})"]
        else:
            h, n = self.current.here, self.current.on_nodes
            per = h.slots if h.slots > 1 else 1
            line = (
                f"estimated cost of study {self.study}: {h.runs} run(s) to train, {h.cached} "
                f"cached; {per} at a time on this machine's {self.cores} cores: "
                f"{hours(h.wall_s)} wall, {(h.cpu_s or 0) / 3600:.1f} CPU-h (run time: "
                f"training {hours(h.train_s)}, evaluation {hours(h.eval_s)})"
            )
            if n is not None:
                line += f"; {hours(n.wall_s)} on {self.nodes} such nodes ({n.slots} at a time)"
            out = [line, f"throughput: {self.throughput}"]
        if self.effect_pp is None:
            return out
        d, e = self.design, f"{self.effect_pp:g} pp"
        how = " with seeds as blocks" if self.blocked else ""
        if self.by_seeds is not None:
            out.append(
                f"a {e} effect needs {self.by_seeds.seeds} seed(s){how} at {d.tasks} task(s) x "
                f"{d.episodes} episodes: {self.by_seeds.when(self.nodes)}"
            )
        else:
            out.append(f"a {e} effect is out of reach of any number of seeds up to the limit")
        if self.blocked:
            alone = (
                "out of reach"
                if self.seeds_independent is None
                else f"{self.seeds_independent} seed(s)"
            )
            out.append(f"assuming independent seeds it needs {alone}")
        if self.by_episodes is not None:
            out.append(
                f"a {e} effect needs {self.by_episodes.episodes} episodes per task and "
                f"evaluation at {d.seeds} seed(s): {self.by_episodes.when(self.nodes)}"
            )
        else:
            floor = (
                ""
                if self.seed_floor_pp is None
                else f" (seeds alone leave {self.seed_floor_pp:.1f} pp)"
            )
            out.append(f"no number of episodes resolves a {e} effect at {d.seeds} seed(s){floor}")
        return out
