"""Tuning eval seeds (ablate/spec/tuning.py): trials are scored on episodes the report never uses."""

from __future__ import annotations

from typing import Any

import pytest

from ablate.plan.runs import plan
from ablate.spec.loading import load_spec
from ablate.spec.models import EvalProtocol, SpecError
from ablate.spec.tuning import default_tuning_seeds, tuning_seeds
from ablate.tune import trial_spec, trial_variant
from core_policy.envs.demos import demo_seed_block
from tests.ablate.conftest import fake_study

pytestmark = pytest.mark.fast

SPACE = {"policy.trend.lambda_future": {"type": "categorical", "choices": [0.0, 1.0]}}


def tuned(eval_: dict[str, Any] | None = None, **search: Any) -> dict[str, Any]:
    return fake_study(
        name="tuned",
        eval=eval_ or {"every_epochs": 2, "episodes": 5, "seeds": [100_000, 100_005]},
        search={"base_variant": "ours", "space": SPACE, **search},
    )


def test_default_block_starts_past_the_report_streams() -> None:
    assert default_tuning_seeds(EvalProtocol(seeds=(100_000,), episodes=20)) == (110_000,)
    # The report's streams end at 100009: the block starts at the next multiple of 10,000.
    two = EvalProtocol(seeds=(100_000, 100_005), episodes=5)
    assert default_tuning_seeds(two) == (110_000, 110_005)
    assert default_tuning_seeds(EvalProtocol(seeds=(0,), episodes=10_000)) == (10_000,)


def test_overlapping_tuning_seeds_are_a_spec_error_naming_the_key(
    fake_benchmark, write_yaml
) -> None:
    # Eval seed 100005's episodes are env seeds 100005..100009; 100008 starts inside them.
    path = write_yaml("tuned.yaml", tuned(eval_seeds=[100_008]))
    with pytest.raises(SpecError) as info:
        load_spec(path)
    message = str(info.value)
    assert "tuned.yaml: search.eval_seeds: tuning eval seed 100008" in message
    assert "overlaps eval seed 100005 of eval.seeds (env seeds 100005..100009)" in message
    # A stream that ends just before the report's first one is fine.
    assert tuning_seeds(load_spec(write_yaml("ok.yaml", tuned(eval_seeds=[99_995])))) == (99_995,)
    # Tuning seeds among themselves, and the demo seeds, are checked like eval.seeds.
    with pytest.raises(SpecError, match=r"search.eval_seeds: eval seeds 200000 and 200002 overlap"):
        load_spec(write_yaml("self.yaml", tuned(eval_seeds=[200_000, 200_002])))
    demos = demo_seed_block(0)[0]
    with pytest.raises(SpecError, match=r"search.eval_seeds: eval seed .* overlaps the demo seeds"):
        load_spec(write_yaml("demo.yaml", tuned(eval_seeds=[demos])))


def test_planned_trial_runs_carry_the_tuning_eval_seeds(fake_benchmark, write_yaml) -> None:
    spec = load_spec(write_yaml("tuned.yaml", tuned()))
    assert tuning_seeds(spec) == (110_000, 110_005)
    variant = trial_variant(spec, 0, {"policy.trend.lambda_future": 1.0})
    trials = plan(trial_spec(spec, [variant]))
    assert trials and all(r.eval.seeds == (110_000, 110_005) for r in trials)
    assert all(r.eval.episodes == 5 and r.eval.every_epochs == 2 for r in trials)
    # Same config, other episodes: the trial's keys are not the study's.
    study = {r.run_key for r in plan(spec) if r.variant == "ours"}
    assert study.isdisjoint(r.run_key for r in trials)
    explicit = load_spec(write_yaml("explicit.yaml", tuned(eval_seeds=[300_000])))
    assert {r.eval.seeds for r in plan(trial_spec(explicit, [variant]))} == {(300_000,)}
