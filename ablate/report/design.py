"""`ablate plan --design` in a work directory: the design report and the cost estimate, with
what earlier studies in the store measured (success, seed-to-seed SD, throughput).

Here, above the planner, because it reads the tracking store and applies the report's own
checkpoint rules and seed-variance estimate; the planner's models (:mod:`ablate.design.power`,
:mod:`ablate.design.throughput`) stay pure functions of the spec and these measurements.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable

from ablate.design.cost import CostReport
from ablate.design.power import Assumptions, DesignReport, design_report
from ablate.design.throughput import study_cost
from ablate.report.checkpoints import CheckpointRule, candidate_evaluations
from ablate.report.evidence import best_k, build_evidence
from ablate.report.seed_variance import estimate_seed_variance
from ablate.rules import DEFAULT_SEED_SD
from ablate.spec.models import StudySpec
from ablate.tracking.results import (
    list_studies,
    load_episode_outcomes,
    load_study_info,
    load_study_runs,
    tidy_table,
)
from ablate.vocab import MIXED
from ablate.workdir import Workdir


def measured_assumptions(
    tracking_uri: str, tasks: list[str], mixed: bool = False
) -> Assumptions | None:
    """Success rate and seed SD measured by the studies in this store on the same tasks.

    ``mixed``: the study being planned trains one policy per seed over all its tasks, so its
    Δ meets the seed variance of a policy's mean over tasks, which mixed studies measure
    directly (a per-task run's seed effects are not shared across tasks that way: its per-task
    SD stands in, an overstatement); per-task planning uses the per-task SD.

    Every study's runs on these tasks are read under its own checkpoint rule as recorded on
    its parent run, with their per-episode records, so the seed variance is estimated as the
    report estimates it (the runs' own luck on the shared states subtracted, nothing else).
    None when the store holds no evaluation on any of the tasks.
    """
    wanted = set(tasks)
    rates, between, episode, df, names, level = [], 0.0, 0.0, 0, [], ""
    corr_sum, corr_df = 0.0, 0  # the studies' seed-block correlations, weighted by their df
    counted: set[str] = set()  # run keys already read: a run copied into another study
    for study in list_studies(tracking_uri):  # (cached there) is one run, counted once
        rule = CheckpointRule.parse(load_study_info(tracking_uri, study).checkpoint_rule)
        runs = load_study_runs(tracking_uri, study)
        records = [r for r in runs if not r.imported and r.run_key not in counted]
        counted |= {r.run_key for r in records}
        tidy = tidy_table(records)
        tidy = tidy[tidy["task"].isin(wanted)]
        candidates = candidate_evaluations(tidy, rule)
        candidates = candidates[~candidates["interim"]] if len(candidates) else candidates
        if candidates.empty:
            continue
        evidence = build_evidence(candidates, load_episode_outcomes(tracking_uri, records))
        mixed = any(r.task == MIXED for r in records)
        sv = estimate_seed_variance(evidence, best_k(rule), mixed=mixed)
        rho = sv.correlation()
        level = sv.blocks.level if sv.blocks is not None else None
        if rho is not None and level is not None:
            corr_sum += rho * level.df
            corr_df += level.df
        rates += [r.point(best_k(rule)) for t in evidence.values() for rs in t.values() for r in rs]
        est = sv.policy if mixed and sv.policy is not None else sv.cell
        if est is not None:
            between += est.between * est.df
            episode += est.episode_part * est.df
            df += est.df
            level = "a policy's mean over tasks, " if est is sv.policy else ""
        names.append(study)
    if not rates:
        return None
    rate = min(max(sum(rates) / len(rates), 0.05), 0.95)
    if df:
        sd = math.sqrt(max(between / df - episode / df, 0.0))
        source = f"measured in {', '.join(names)} ({level}{df} seed df)"
    else:
        sd = DEFAULT_SEED_SD
        source = f"success measured in {', '.join(names)}; seed SD 10 pp default (one seed)"
    seed_corr = corr_sum / corr_df if corr_df else None
    where = f"measured in {', '.join(names)} ({corr_df} interaction df)" if corr_df else ""
    return Assumptions(rate, sd, 0.0, source, seed_corr, where)


def design_report_in(
    spec: StudySpec, wd: Workdir, effect_pp: float | None, seed_corr: float | None = None
) -> DesignReport:
    """The design report of ``spec`` in work directory ``wd``: assumptions measured by its earlier
    studies when there are any (``seed_corr``, the correlation of two variants' seed effects at
    one seed, given overrides the measured one), clipped-target fractions from its demo cache or
    the benchmark's expert-length table."""
    from ablate.design.clipping import clipped_fractions
    from ablate.spec.loading import resolve_variants
    from ablate.tracking.tracker import Tracker

    measured = (
        measured_assumptions(wd.tracking_uri, list(spec.tasks), spec.training == "mixed")
        if Tracker.store_exists(wd)
        else None
    )
    clipping = clipped_fractions(spec, resolve_variants(spec), wd.data_dir)
    if seed_corr is not None:
        measured = dataclasses.replace(
            measured or Assumptions(), seed_corr=seed_corr, seed_corr_source="--seed-correlation"
        )
    return design_report(spec, measured, effect_pp, clipping)


def design_and_cost(
    spec: StudySpec,
    wd: Workdir,
    effect_pp: float | None,
    nodes: int | None,
    note: Callable[[str], None] = print,
    seed_corr: float | None = None,
) -> tuple[DesignReport, CostReport]:
    """What `ablate plan SPEC --design` prints: the design report and the study's cost."""
    from ablate.plan.runs import plan
    from ablate.tracking.timings import finished_runs

    report = design_report_in(spec, wd, effect_pp, seed_corr)
    finished, measured = finished_runs(wd)
    cost = study_cost(
        spec,
        plan(spec),
        wd.data_dir,
        finished,
        measured,
        report.design,
        report.assumptions,
        effect_pp,
        nodes,
        note=note,
    )
    return report, cost
