"""The throughput behind ``ablate plan SPEC --design``'s cost estimate.

- Workload: per planned run, its optimizer steps and evaluation cycles
  (:mod:`ablate.design.workload`).
- Throughput: from finished runs of the same shape in the work directory first (the seconds
  they logged as ``time/train_s`` and ``time/eval_s`` over the steps and cycles their own config
  implies; the tracking layer reads them, :mod:`ablate.tracking.timings`, and hands them here as
  :class:`MeasuredRun`), else a short calibration on this machine (:mod:`ablate.design.calibrate`).
  Measured evaluation rates include episodes that stopped at success; calibrated ones assume
  every episode runs to max_steps, an upper bound, and the output says which it used.

The arithmetic is :mod:`ablate.design.cost`; this module gathers its rates and puts it together.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path
from typing import Any

from ablate.design.cost import (
    Cluster,
    CostReport,
    DesignCost,
    Estimate,
    Rates,
    RunWork,
    estimate,
    min_detectable_pp,
    smallest,
    with_episodes,
    with_seeds,
)
from ablate.design.power import Assumptions, Design
from ablate.design.workload import (
    Lengths,
    MeasuredRun,
    Shaped,
    cores,
    measured_work,
    planned_work,
)
from ablate.plan.runs import RunSpec
from ablate.spec.models import (
    MAX_EPISODES,
    MAX_SEEDS,
    EvalProtocol,
    StudySpec,
)


def measured_rates(
    measured: list[MeasuredRun], data_dir: Path, memo: Lengths
) -> tuple[dict[str, float], dict[str, float], int, int]:
    """(thread-seconds per step by shape, seconds per slot-cycle by eval shape, runs used, of
    which how many did not record their CPUs)."""
    steps: dict[str, list[float]] = {}
    cycles: dict[str, list[float]] = {}
    used = unrecorded = 0
    for m in measured:
        s = measured_work(m, data_dir, memo)
        if s is None:
            continue
        w, epochs = s.work, s.train.epochs
        done = max(0, epochs - m.resumed_from_epoch) / epochs
        evals = EvalProtocol.model_validate(m.identity["eval"]).eval_epochs(epochs)
        evals_done = sum(e > m.resumed_from_epoch for e in evals) / max(1, len(evals))
        if w.train_steps * done > 0 and m.train_s > 0:
            acc = steps.setdefault(w.shape, [0.0, 0.0])
            acc[0] += m.train_s * w.threads
            acc[1] += w.train_steps * done
            used += 1
            unrecorded += m.cpus is None
        if w.slot_cycles * evals_done > 0:
            acc = cycles.setdefault(w.eval_shape, [0.0, 0.0])
            acc[0] += m.eval_s
            acc[1] += w.slot_cycles * evals_done
    return (
        {k: t / n for k, (t, n) in steps.items()},
        {k: t / n for k, (t, n) in cycles.items()},
        used,
        unrecorded,
    )


class _Calibration:
    """Calibrated rates for the shapes no finished run measured (see ablate.design.calibrate)."""

    def __init__(self, cache: Any) -> None:
        self.cache = cache

    def _what(self, s: Shaped) -> tuple[dict, dict, list[dict]]:
        w, h = s.work, s.policy.horizon
        train = {"shape": w.shape, "threads": w.threads}
        call = {"policy": s.policy.model_dump(mode="json"), "batch": w.batch, "threads": w.threads}
        envs = [
            {
                "benchmark": s.benchmark.model_dump(mode="json"),
                "task": t,
                "n_obs": h.n_obs,
                "n_action": h.n_action,
                "seed": s.eval_seed,
            }
            for t in s.tasks
        ]
        return train, call, envs

    def pending(self, s: Shaped) -> bool:
        train, call, envs = self._what(s)
        keys = [("train", train), ("call", call), *(("env", e) for e in envs)]
        return not all(self.cache.has(kind, what) for kind, what in keys)

    def train(self, s: Shaped) -> float:
        from ablate.design.calibrate import train_step_seconds

        what = self._what(s)[0]
        return self.cache.get_or_measure(
            "train", what, lambda: train_step_seconds(s.policy, s.train, s.work.threads)
        )

    def eval(self, s: Shaped) -> float:
        """Seconds per env-slot cycle: (one batched call + batch x n_action env steps) / batch."""
        from ablate.design.calibrate import env_step_seconds, predict_seconds

        w, h = s.work, s.policy.horizon
        _, call, envs = self._what(s)
        predict = self.cache.get_or_measure(
            "call", call, lambda: predict_seconds(s.policy, w.batch, w.threads)
        )
        env = [
            self.cache.get_or_measure(
                "env",
                e,
                lambda e=e: env_step_seconds(
                    s.benchmark.name,
                    dict(s.benchmark.options),
                    e["task"],
                    h.n_obs,
                    h.n_action,
                    s.eval_seed,
                ),
            )
            for e in envs
        ]
        if not any(env):  # no evaluator: the runs train without evaluating
            return 0.0
        return (predict / max(1, w.threads) + w.batch * h.n_action * sum(env) / len(env)) / w.batch


def rates_for(
    planned: list[Shaped],
    measured: list[MeasuredRun],
    data_dir: Path,
    memo: Lengths,
    note: Callable[[str], None] | None = None,
    cache: Any = None,
) -> tuple[Rates, str]:
    """Rates for every shape of the plan (measured first, else calibrated here; GPU runs only
    from measurements: calibration times the CPU), and where they came from, in words."""
    from ablate.design.calibrate import CalibrationCache

    train_m, eval_m, used, unrecorded = measured_rates(measured, data_dir, memo)
    rates = Rates()
    calibration = _Calibration(cache or CalibrationCache())
    pending = {
        s.work.eval_shape
        for s in planned
        if not s.gpus
        and (s.work.shape not in train_m or s.work.eval_shape not in eval_m)
        and calibration.pending(s)
    }
    if pending and note is not None:
        note(f"calibrating throughput on this machine: {len(pending)} model shape(s), once")
    counts: dict[str, set[str]] = {"measured": set(), "calibrated": set()}
    for s in planned:
        w = s.work
        for key, table, target in (
            (w.shape, train_m, rates.train),
            (w.eval_shape, eval_m, rates.eval),
        ):
            if key in target:
                continue
            if key in table:
                target[key], rates.sources[key] = table[key], "measured"
            elif s.gpus:
                continue  # no rate: the estimate says it cannot tell
            else:
                is_train = target is rates.train
                target[key] = calibration.train(s) if is_train else calibration.eval(s)
                rates.sources[key] = "calibrated"
            counts[rates.sources[key]].add(w.shape)
    words = []
    if counts["measured"]:
        words.append(
            f"measured on {used} finished run(s) in this work directory "
            f"({len(counts['measured'])} shape(s))"
            + (f"; {unrecorded} did not record their CPUs: 1 assumed" if unrecorded else "")
        )
    if counts["calibrated"]:
        words.append(
            f"calibrated on this machine ({len(counts['calibrated'])} shape(s); a calibrated "
            f"evaluation assumes every episode runs to max_steps: an upper bound)"
        )
    if any(s.gpus and s.work.shape not in rates.train for s in planned):
        words.append("GPU runs need a finished run to measure: calibration times the CPU")
    words.append("not counted: building demos (once per dataset and node)")
    return rates, "; ".join(words)


def study_cost(
    spec: StudySpec,
    runs: list[RunSpec],
    data_dir: Path,
    finished: set[str],
    measured: list[MeasuredRun],
    design: Design,
    assumptions: Assumptions,
    effect_pp: float | None = None,
    nodes: int | None = None,
    note: Callable[[str], None] | None = None,
    cache: Any = None,
) -> CostReport:
    """The cost report of ``spec``'s design, and with ``effect_pp`` of the smallest designs that
    resolve it (``finished``: run keys FINISHED in the work directory; ``measured``: their
    timings, from ablate.tracking.timings)."""
    here = cores()
    memo: Lengths = {}
    planned = planned_work(runs, data_dir, finished, memo)
    if planned is None:
        rates, words, works = Rates(), "", None
    else:
        # A design with more seeds or episodes retrains cells that are cached now.
        needed = planned if effect_pp is not None else [s for s in planned if not s.work.cached]
        rates, words = rates_for(needed, measured, data_dir, memo, note, cache)
        works = [s.work for s in planned]

    def costed(seeds: int, episodes: int, ws: list[RunWork] | None) -> DesignCost:
        if ws is None:
            blank = Estimate(0, 0, 0, None, None, None, None)
            return DesignCost(seeds, episodes, blank, blank if nodes else None)
        on = estimate(ws, rates, Cluster(here, nodes)) if nodes else None
        return DesignCost(seeds, episodes, estimate(ws, rates, Cluster(here)), on)

    report = CostReport(
        spec.name,
        here,
        nodes,
        design,
        costed(design.seeds, design.episodes, works),
        words,
        unknown=""
        if works is not None
        else "the benchmark knows no episode lengths before "
        "its demos exist, so the optimizer steps are unknown",
        effect_pp=effect_pp,
    )
    if works is not None and report.current is not None and report.current.here.missing:
        report.unknown = "no throughput for some shapes (GPU runs are not calibrated)"
    if effect_pp is None:
        return report
    seeds = smallest(design, assumptions, effect_pp, "seeds", MAX_SEEDS)
    report.blocked = assumptions.seed_corr is not None
    if report.blocked:
        report.seeds_independent = smallest(
            design, assumptions.independent(), effect_pp, "seeds", MAX_SEEDS
        )
    if seeds is not None:
        ws = None if works is None else with_seeds(works, seeds)
        report.by_seeds = costed(seeds, design.episodes, ws)
    per_eval_seed = len(spec.eval.seeds)
    episodes = smallest(design, assumptions, effect_pp, "episodes", MAX_EPISODES * per_eval_seed)
    if episodes is not None:
        per_seed = math.ceil(episodes / per_eval_seed)
        ws = None if works is None else with_episodes(works, per_seed)
        report.by_episodes = costed(design.seeds, per_seed * per_eval_seed, ws)
    report.seed_floor_pp = min_detectable_pp(replace(design, episodes=10**12), assumptions)
    return report
