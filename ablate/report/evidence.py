"""Selected evaluations + per-episode records -> the evidence the report's intervals rest on.

The bridge between the tidy results (one row per run, task and candidate evaluation) and
:mod:`ablate.report.uncertainty`, which knows nothing of MLflow or pandas.
"""

from __future__ import annotations

import pandas as pd

from ablate.report.checkpoints import CheckpointRule
from ablate.report.uncertainty import Evaluation, RunEvidence
from ablate.tracking.results import EpisodeOutcomes


def best_k(rule: CheckpointRule) -> int | None:
    """The K of a selecting rule; None for rules with a single candidate evaluation."""
    return rule.value if rule.kind == "best_k_mean" else None


def build_evidence(
    candidates: pd.DataFrame, outcomes: EpisodeOutcomes
) -> dict[str, dict[str, list[RunEvidence]]]:
    """label -> task -> one RunEvidence per run, from ``checkpoints.candidate_evaluations``.

    Counts come from the episode records when the run has them (exact), else from the logged
    success fraction and episode count. Published numbers become fixed values.
    """
    out: dict[str, dict[str, list[RunEvidence]]] = {}
    if candidates.empty:
        return out
    for (label, task, run_id), rows in candidates.groupby(["label", "task", "run_id"], sort=False):
        first = rows.iloc[0]
        if bool(first["imported"]):
            run = RunEvidence(int(first["seed"]), fixed=float(rows["success"].iloc[-1]))
        else:
            evals = tuple(
                _evaluation(outcomes.get((str(run_id), str(task), int(r.epoch))), r)
                for r in rows.sort_values("epoch").itertuples()
            )
            run = RunEvidence(int(first["seed"]), tuple(e for e in evals if e.episodes))
            if not run.evaluations:
                continue
        out.setdefault(str(label), {}).setdefault(str(task), []).append(run)
    return out


def _evaluation(episodes: dict[tuple[int, int], bool] | None, row) -> Evaluation:
    if episodes:
        return Evaluation(int(row.epoch), sum(episodes.values()), len(episodes), episodes)
    n = int(row.episodes)
    return Evaluation(int(row.epoch), round(float(row.success) * n), n)
