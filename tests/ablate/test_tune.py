"""ablate tune: real Optuna RDB storage, real Ray, real MLflow (sqlite), real MetaWorld."""

from __future__ import annotations

from typing import Any

import optuna
import pytest
import yaml
from mlflow import MlflowClient
from optuna.distributions import CategoricalDistribution
from optuna.trial import TrialState, create_trial
from pydantic import ValidationError
from typer.testing import CliRunner

from ablate import vocab
from ablate.cli import app
from ablate.spec.loading import load_spec
from ablate.spec.search import SearchSpec, decode_params, point_to_diff
from ablate.tune import TuneError, best_variant_yaml, open_study, tune
from ablate.workdir import Workdir

from .conftest import tiny_study

# Tuning runs trials through the suite's one Ray (tests/conftest.py), on real MetaWorld.
pytestmark = [pytest.mark.ray, pytest.mark.sim, pytest.mark.usefixtures("ray_cluster")]

SPACE = {"policy.trend.lambda_future": {"type": "categorical", "choices": [0.0, 1.0]}}


def _spec(write_yaml, train: dict[str, Any] | None = None, **search: Any):
    body = tiny_study(
        name="tiny-tune",
        seeds=[0],
        variants=[{"name": "ours", "axis": "guidance"}],
        baseline="ours",
        search={
            "base_variant": "ours",
            "trials": 3,
            "sampler": {"name": "tpe", "seed": 0, "n_startup_trials": 10},
            "pruner": {"name": "none"},
            "space": SPACE,
            **search,
        },
    )
    if train is not None:
        body["train"] = train
    return load_spec(write_yaml("tune.yaml", body))


def _trained_runs(workdir: Workdir, study: str) -> list:
    client = MlflowClient(workdir.tracking_uri)
    exp = client.get_experiment_by_name(study)
    runs = client.search_runs([exp.experiment_id], f"tags.`{vocab.TAG_KIND}` = '{vocab.KIND_RUN}'")
    return runs


def test_search_space_validation_and_decoding() -> None:
    with pytest.raises(ValidationError, match=r"must start with policy\., train\. or data\."):
        SearchSpec.model_validate(
            {"space": {"trend.lambda_future": {"type": "float", "low": 0, "high": 1}}}
        )
    with pytest.raises(ValidationError, match="must be below high"):
        SearchSpec.model_validate({"space": {"train.lr": {"type": "float", "low": 1, "high": 1}}})
    with pytest.raises(ValidationError, match="log range needs low > 0"):
        SearchSpec.model_validate(
            {"space": {"train.lr": {"type": "float", "low": 0, "high": 1, "log": True}}}
        )
    space = SearchSpec.model_validate(
        {"space": {"policy.trend.offsets": {"type": "categorical", "choices": [[5, 10], [2]]}}}
    ).space
    assert decode_params({"policy.trend.offsets": "[2]"}, space) == {"policy.trend.offsets": [2]}
    assert point_to_diff({"policy.trend.offsets": [2], "train.lr": 0.1}) == {
        "policy": {"trend": {"offsets": [2]}},
        "train": {"lr": 0.1},
    }


def test_search_resume_and_duplicate_configs(write_yaml, workdir: Workdir) -> None:
    spec = _spec(write_yaml)
    first = tune(spec, workdir, max_parallel=2)
    assert [t.state for t in first.trials] == ["COMPLETE"] * 3 and first.added == 3
    # Two choices, three trials: at least one trial repeats a config and reuses its run.
    trained = [
        r for r in _trained_runs(workdir, spec.name) if vocab.TAG_SOURCE_RUN not in r.data.tags
    ]
    keys = {r.data.tags[vocab.TAG_RUN_KEY] for r in trained}
    assert len(trained) == len(keys) <= 2
    assert all(r.info.status == "FINISHED" for r in _trained_runs(workdir, spec.name))
    assert {r.data.tags[vocab.TAG_TRIAL] for r in _trained_runs(workdir, spec.name)} == {
        "0",
        "1",
        "2",
    }

    # A crashed driver leaves a RUNNING trial behind; the next call fails and retries it.
    study = open_study(spec, workdir)
    orphan = study.ask()
    orphan.suggest_categorical("policy.trend.lambda_future", [0.0, 1.0])
    again = tune(spec, workdir, trials=4)
    states = {t.number: t.state for t in again.trials}
    assert states[orphan.number] == "FAIL"
    assert again.added == 1  # only the missing trial
    assert sum(s == "COMPLETE" for s in states.values()) == 4
    retried = [t for t in again.trials if t.number > orphan.number]
    assert retried[0].params == {
        "policy.trend.lambda_future": orphan.params["policy.trend.lambda_future"]
    }

    best = yaml.safe_load(best_variant_yaml(spec, workdir))
    assert best[0]["diff"]["policy"]["trend"]["lambda_future"] in (0.0, 1.0)
    # The same answer through the command line, paste-ready.
    args = ["tune", str(write_yaml.path("tune.yaml")), "--best", "--workdir", str(workdir.root)]
    result = CliRunner().invoke(app, args)
    assert result.exit_code == 0, result.output
    assert yaml.safe_load(result.stdout) == best


def test_pruning_stops_a_trial_with_bad_intermediate_results(write_yaml, workdir: Workdir) -> None:
    spec = _spec(
        write_yaml,
        train={"epochs": 8, "batch_size": 32, "warmup_steps": 2},
        trials=2,
        pruner={"name": "median", "startup_trials": 1, "warmup_evals": 0},
    )
    study = open_study(spec, workdir)
    # A perfect earlier trial: every later trial is worse at every evaluated epoch.
    study.add_trial(
        create_trial(
            params={"policy.trend.lambda_future": 1.0},
            distributions={"policy.trend.lambda_future": CategoricalDistribution([0.0, 1.0])},
            value=1.0,
            intermediate_values={2: 1.0, 4: 1.0, 6: 1.0, 8: 1.0},
        )
    )
    out = tune(spec, workdir, max_parallel=1)
    ours = [t for t in out.trials if t.number == 1]
    assert ours[0].state == "PRUNED"
    run = next(r for r in _trained_runs(workdir, spec.name) if r.data.tags[vocab.TAG_TRIAL] == "1")
    assert run.info.status == "KILLED"
    assert run.data.tags.get(vocab.TAG_PRUNED) == "true"
    history = MlflowClient(workdir.tracking_uri).get_metric_history(run.info.run_id, "loss")
    assert max(m.step for m in history) < 8  # stopped before training to the end
    assert (
        optuna.load_study(study_name=spec.name, storage=workdir.optuna_storage).trials[1].state
        == TrialState.PRUNED
    )


def test_report_of_a_tuning_study_adds_tuning_figures(
    write_yaml, workdir: Workdir, tmp_path
) -> None:
    from ablate.report.build import ReportOptions, make_report

    spec = _spec(write_yaml, trials=2)
    tune(spec, workdir, max_parallel=2)
    options = ReportOptions(figure=True, optuna_storage=workdir.existing_optuna_storage)
    result = make_report(spec.name, workdir.tracking_uri, tmp_path / "rep", options)
    names = {p.name for p in result.paths}
    assert {"per_task.md", "summary.md", "ablation.png", "tuning_history.png"} <= names
    table = (tmp_path / "rep" / "per_task.csv").read_text().splitlines()[0]
    assert "trial-000" in table and "trial-001" in table
    # Trials are scored on the tuning eval seeds, never on the report's (eval.seeds: 100000).
    seeds = {r.data.params["eval.seeds"] for r in _trained_runs(workdir, spec.name)}
    assert seeds == {"[110000]"}
    # By the spec file: its own plan (ours on the report's seeds, never run) and the trials its
    # latest `ablate tune` recorded.
    path = str(write_yaml.path("tune.yaml"))
    make_report(path, workdir.tracking_uri, tmp_path / "spec", ReportOptions(reps=50))
    md = (tmp_path / "spec" / "per_task.md").read_text()
    assert "| trial-000 | trial-001 |" in md
    assert "and the tuning trials recorded at its latest `ablate tune`" in md
    assert "ours: 1 planned run(s) not started: drawer-open-v3 seed 0" in md


def test_a_tuning_whose_every_trial_fails_stops_with_the_error(write_yaml, workdir, ray_cluster):
    """A batch that completes nothing ends the search (it used to ask for trials forever)."""
    spec = _spec(write_yaml, trials=3)
    ray_cluster.arm(", ".join(f"trial-{n:03d}:1" for n in range(12)))
    with pytest.raises(TuneError, match=r"every trial of the last batch failed \(trial-000"):
        tune(spec, workdir, max_parallel=1)
    ray_cluster.disarm()
    study = open_study(spec, workdir, create=False)
    assert {t.state for t in study.trials} == {TrialState.FAIL}
    assert len(study.trials) <= 2  # one batch, not an endless stream of them
