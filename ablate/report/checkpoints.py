"""Checkpoint selections: the rows of the tidy results a checkpoint rule keeps per run and task.

The rule itself (parsing, naming) is ``ablate.rules.CheckpointRule``.

Papers in this field disagree here and the choice moves numbers by several points: DP3 reports
the mean of the best 5 evaluations over training, others a fixed epoch or the last one. The rule
is therefore a value that is parsed from a string (spec, parent-run tag or CLI) and named in
every table and caption, never an implicit default hidden in code.

Rules (string form):
    last            the highest evaluated epoch of a finished run
    epoch:N         exactly epoch N (a cell without an evaluation at N is missing, not nearest)
    best_k_mean:K   per run and task, the mean success of the K best evaluated epochs (DP3);
                    runs with fewer than K evaluations use all they have (reported in notes)
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from ablate import vocab
from ablate.rules import DEFAULT_RULE, CheckpointRule, CheckpointRuleError, RuleKind

if TYPE_CHECKING:  # pandas is imported by the selections below, not by spec validation
    import pandas as pd

__all__ = ["DEFAULT_RULE", "CheckpointRule", "CheckpointRuleError", "RuleKind",
           "candidate_evaluations", "select_checkpoints"]  # fmt: skip

# The tidy columns, reduced to one row per run and task, plus how many evaluations it had and
# whether the run behind it is still unfinished (its latest evaluations, labelled interim).
SELECTED_COLUMNS = [*vocab.TIDY_COLUMNS, "n_evals", "interim"]


def candidate_evaluations(tidy: pd.DataFrame, rule: CheckpointRule | str) -> pd.DataFrame:
    """The evaluations the rule chooses among, per run and task (tidy rows plus ``interim``).

    'last' and 'best_k_mean' need a run's whole history, so they use finished runs; a run that
    has not finished (still training, or interrupted) stands in with the evaluations it has so
    far, flagged ``interim`` so that no table mixes it silently with final results. (One
    attempt per run identity is kept upstream, a finished one when there is one.) 'epoch:N'
    is final once evaluated, so it never needs the flag. Imported runs carry a single
    evaluation selected by their authors' rule, taken as is.
    """
    import pandas as pd

    rule = CheckpointRule.parse(rule)
    if tidy.empty:
        return pd.DataFrame(columns=[*vocab.TIDY_COLUMNS, "interim"])
    keys = ["run_id", "task"]
    frame = tidy.sort_values([*keys, "epoch"], kind="stable").copy()
    imported = frame["imported"].astype(bool)
    frame["interim"] = (
        rule.needs_finished_run & ~imported & (frame["status"] != "FINISHED")
    ).astype(bool)
    published = frame[imported].groupby(keys).tail(1)
    measured = frame[~imported]
    if rule.kind == "last":
        measured = measured.groupby(keys).tail(1)
    elif rule.kind == "epoch":
        measured = measured[measured["epoch"] == rule.value].groupby(keys).tail(1)
    return pd.concat([measured, published]) if len(published) else measured


def select_checkpoints(tidy: pd.DataFrame, rule: CheckpointRule | str) -> pd.DataFrame:
    """Reduce the tidy eval table (one row per run, task, epoch) to one row per run and task.

    ``epoch`` is the chosen epoch (NaN for best_k_mean, which averages several); ``n_evals`` is
    how many evaluations the run had on that task; ``interim`` marks unfinished runs (see
    candidate_evaluations).
    """
    import pandas as pd

    rule = CheckpointRule.parse(rule)
    frame = candidate_evaluations(tidy, rule)
    if frame.empty:
        return pd.DataFrame(columns=SELECTED_COLUMNS)
    keys = ["run_id", "task"]
    n_evals = tidy.groupby(keys).size().rename("n_evals")
    imported = frame["imported"].astype(bool)
    if rule.kind == "best_k_mean":
        measured = frame[~imported]
        best = (
            measured.sort_values(
                [*keys, "success", "epoch"], ascending=[True, True, False, True], kind="stable"
            )
            .groupby(keys)
            .head(rule.value)
        )
        agg = best.groupby(keys).agg(success=("success", "mean"), episodes=("episodes", "max"))
        picked = best.groupby(keys).head(1).drop(columns=["success", "episodes"])
        picked = picked.merge(agg, left_on=keys, right_index=True)
        picked["epoch"] = float("nan")
        frame = pd.concat([picked, frame[imported]]) if imported.any() else picked
    if frame.empty:
        return pd.DataFrame(columns=SELECTED_COLUMNS)
    out = frame.merge(n_evals, left_on=keys, right_index=True)
    out["epoch"] = out["epoch"].astype(float)
    out["episodes"] = out["episodes"].astype(int)
    out["success"] = out["success"].astype(float)
    out["interim"] = out["interim"].astype(bool)
    return out[SELECTED_COLUMNS].reset_index(drop=True)
