"""Extra evaluations (`ablate eval`): a finished run's checkpoint evaluated again.

Each is an MLflow child run of the evaluated run, ``ablate.kind = extra_eval``, holding the same
metrics and episode table as a training evaluation (``eval/success/<task>``,
``episodes/<epoch>.json``) at the checkpoint's epoch, and tags naming what it evaluated. The
study's readers select ``ablate.kind = run`` and so never mix them into a report;
:func:`load_extra_evals` reads them back for ``ablate report --include-extra-evals``.
"""

from __future__ import annotations

import tempfile
from dataclasses import dataclass, field

from mlflow.tracking import MlflowClient

from ablate import vocab
from ablate.tracking import store
from ablate.tracking.results import read_episode_rows
from ablate.tracking.rollouts import rollout_artifacts


@dataclass
class ExtraEval:
    """One extra evaluation: per task, (successes, episodes)."""

    run_id: str
    of_run_id: str
    name: str  # the evaluated run's name (variant/task/seed)
    run_key: str
    epoch: int
    eval_seed: int
    outcomes: dict[str, tuple[int, int]] = field(default_factory=dict)
    media: list[str] = field(default_factory=list)  # rollouts/... artifacts of this run


def load_extra_evals(tracking_uri: str, study: str) -> list[ExtraEval]:
    """Every finished extra evaluation of ``study``'s runs, oldest first."""
    client = MlflowClient(tracking_uri)
    exp = client.get_experiment_by_name(study)
    if exp is None:
        return []
    flt = f"tags.`{vocab.TAG_KIND}` = '{vocab.KIND_EXTRA_EVAL}' and attributes.status = 'FINISHED'"
    out = []
    for run in sorted(
        store.search_runs(client, [exp.experiment_id], flt), key=lambda r: r.info.start_time
    ):
        tags = run.data.tags
        name = f"{tags[vocab.TAG_VARIANT]}/{tags[vocab.TAG_TASK]}/s{tags[vocab.TAG_SEED]}"  # RunSpec.name
        extra = ExtraEval(
            run.info.run_id,
            tags[vocab.TAG_EVAL_OF],
            name,
            tags[vocab.TAG_RUN_KEY],
            int(tags[vocab.TAG_EVAL_EPOCH]),
            int(tags[vocab.TAG_EVAL_SEED]),
        )
        with tempfile.TemporaryDirectory() as tmp:
            for row in read_episode_rows(client, run.info.run_id, tmp, run.info.artifact_uri):
                k, n = extra.outcomes.get(row["task"], (0, 0))
                extra.outcomes[row["task"]] = (k + bool(row["success"]), n + 1)
        extra.media = rollout_artifacts(client, run.info.run_id)
        out.append(extra)
    return out
