"""ablate plan --design: the planner's numbers follow from the design and agree with the
intervals the report will actually compute (same variance model, checked by simulation)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from ablate.cli import app
from ablate.design.power import Assumptions, Design, delta_sd
from tests.ablate._study_store import StudyWriter, store_uri
from tests.ablate.conftest import tiny_study
from tests.ablate.report.test_uncertainty import posterior
from tests.ablate.report.worlds import iid_study

runner = CliRunner()


@pytest.mark.fast
def test_closed_form_per_task_and_mixed():
    a = Assumptions(success_rate=0.5, seed_sd=0.1)
    per_task = Design(tasks=6, seeds=3, episodes=10, training="per_task", checkpoint="last")
    expected = np.sqrt((2 * 0.01 + 2 * 0.25 / 10) / 18)
    assert delta_sd(per_task, a) == pytest.approx(expected)
    # A mixed run's seed effect is shared by every task, so tasks do not average it away.
    mixed = Design(tasks=6, seeds=3, episodes=10, training="mixed", checkpoint="last")
    assert delta_sd(mixed, a) > delta_sd(per_task, a)
    # Pairing credit and more episodes shrink it; seeds shrink both levels.
    assert delta_sd(per_task, Assumptions(episode_corr=0.5)) < delta_sd(per_task, a)


@pytest.mark.fast
def test_seeds_as_blocks_keep_only_the_interactions_share_of_the_seed_variance():
    """Variants of one seed correlated at r: a Δ keeps 2 sigma^2 (1 - r) / S of the seed level;
    with one seed the report cannot measure r, so the planner keeps independent seeds too."""
    mixed = Design(tasks=6, seeds=3, episodes=20, training="mixed", checkpoint="last")
    blocked = Assumptions(success_rate=0.5, seed_sd=0.1, seed_corr=0.75)
    expected = np.sqrt(2 * 0.01 * 0.25 / 3 + 2 * 0.25 / 20 / (3 * 6))
    assert delta_sd(mixed, blocked) == pytest.approx(expected)
    assert delta_sd(mixed, blocked.independent()) == pytest.approx(
        delta_sd(mixed, Assumptions(success_rate=0.5, seed_sd=0.1))
    )
    one = Design(tasks=6, seeds=1, episodes=20, training="mixed", checkpoint="last")
    assert delta_sd(one, blocked) == delta_sd(one, blocked.independent())


def test_planned_half_width_matches_the_report_intervals():
    """The planned half-width, with the simulation's own p(1-p), is the width the posterior
    then reports on studies of that design (within 15%)."""
    rng = np.random.default_rng(11)
    widths = []
    for i in range(60):
        evidence, _, _ = iid_study(rng, 6, 3, 10)
        d = posterior(evidence, reps=1000, seed=i).delta("x", "y").interval
        widths.append((d.high - d.low) / 2)
    mean_pq = 0.5 - (0.2**2 + 0.2 * 0.8 + 0.8**2) / 3  # E[p(1-p)] for p ~ U(0.2, 0.8)
    rate = 0.5 + np.sqrt(0.25 - mean_pq)  # a p with that p(1-p)
    planned = 1.96 * delta_sd(Design(6, 3, 10, "per_task", "last"), Assumptions(rate, 0.1))
    assert np.mean(widths) == pytest.approx(planned, rel=0.15)


@pytest.mark.sim
@pytest.mark.subprocess  # the design's cost estimate calibrates a training and an evaluation step
def test_cli_design_json_and_effect_warning(write_yaml, tmp_path: Path) -> None:
    spec = write_yaml("s.yaml", tiny_study())
    wd = ["--workdir", str(tmp_path / "wd")]
    result = runner.invoke(app, ["plan", str(spec), "--design", "--json", *wd])
    assert result.exit_code == 0, result.output
    design = json.loads(result.stdout)
    assert {"min_detectable_effect_pp", "delta_half_width_pp", "variants"} <= set(design)
    assert design["min_detectable_effect_pp"] > design["delta_half_width_pp"] > 0
    assert "defaults" in design["assumptions"]["source"]
    assert design["seed_sd_observable"]  # tiny_study has 2 seeds
    text = runner.invoke(app, ["plan", str(spec), "--design", "--effect", "5", *wd])
    assert text.exit_code == 0
    assert "minimum detectable effect" in text.output
    assert "warning: this design cannot resolve an effect of 5 pp" in text.output
    # Both ways: independent seeds, and seeds as blocks at a stated correlation.
    both = runner.invoke(
        app, ["plan", str(spec), "--design", "--json", "--seed-correlation", "0.7",
              "--effect", "20", "--set", "eval.episodes=100", *wd],
    )  # fmt: skip
    assert both.exit_code == 0, both.output
    both = json.loads(both.stdout)
    assert both["seeds_as_blocks"] and both["assumptions"]["seed_corr"] == 0.7
    alone = both["independent_seeds"]
    assert both["min_detectable_effect_pp"] < alone["min_detectable_effect_pp"]
    smallest = both["smallest_designs"]
    assert (
        smallest["seeds_as_blocks"] and smallest["seeds_independent"] >= smallest["seeds"]["seeds"]
    )
    one = runner.invoke(app, ["plan", str(spec), "--design", "--set", "seeds=[0]", *wd])
    assert one.exit_code == 0, one.output
    assert "one seed per cell" in one.output and "under-cover" in one.output
    big = ["--set", "seeds=[0,1,2,3,4,5,6,7,8,9]", "--set", "eval.episodes=200"]
    fine = runner.invoke(app, ["plan", str(spec), "--design", "--effect", "50", *big, *wd])
    assert fine.exit_code == 0, fine.output
    assert "warning" not in fine.output
    assert not (tmp_path / "wd" / "mlflow.db").exists()  # planning creates no store


@pytest.mark.sim
@pytest.mark.subprocess
def test_design_uses_an_earlier_study_on_the_same_tasks(write_yaml, tmp_path: Path) -> None:
    raw = tiny_study()
    spec = write_yaml("s.yaml", raw)
    root = tmp_path / "wd"
    root.mkdir()
    w = StudyWriter(store_uri(root), root, "earlier")
    w.parent(rule="last")
    task = raw["tasks"][0]
    for seed, rate in enumerate((0.2, 0.5, 0.8)):  # a large seed-to-seed spread
        w.run("dp3", "guidance", task, seed, {task: {5: rate}}, episodes=100)
    result = runner.invoke(app, ["plan", str(spec), "--design", "--json", "--workdir", str(root)])
    assert result.exit_code == 0, result.output
    a = json.loads(result.stdout)["assumptions"]
    assert "measured in earlier" in a["source"]
    assert a["success_rate"] == pytest.approx(0.5)
    # Measured as the report measures it: the three runs met the same 100 states (their first
    # 20, 50, 80 succeed), so the seeds x states residual is the runs' own luck.
    table = np.array([np.arange(100) < 100 * r for r in (0.2, 0.5, 0.8)], dtype=float)
    resid = table - table.mean(1, keepdims=True) - table.mean(0, keepdims=True) + table.mean()
    own_luck = (resid**2).sum() / (2 * 99) / 100
    assert a["seed_sd"] == pytest.approx(np.sqrt(table.mean(1).var(ddof=1) - own_luck))


@pytest.mark.sim
@pytest.mark.subprocess
def test_a_run_cached_into_another_study_is_counted_once(write_yaml, tmp_path: Path) -> None:
    """Runs copied into a second study (same run keys, as `ablate run` caches them) add no
    degrees of freedom to the measured seed variance."""
    from ablate import vocab

    raw = tiny_study()
    spec = write_yaml("s.yaml", raw)
    root = tmp_path / "wd"
    root.mkdir()
    task = raw["tasks"][0]
    keys = []
    for name in ("earlier", "later"):
        w = StudyWriter(store_uri(root), root, name)
        w.parent(rule="last")
        for seed, rate in enumerate((0.2, 0.5, 0.8)):
            run_id = w.run("dp3", "guidance", task, seed, {task: {5: rate}}, episodes=100)
            if name == "earlier":
                keys.append(w.tracker.client.get_run(run_id).data.tags[vocab.TAG_RUN_KEY])
            else:  # the same run, cached into the later study under its key
                w.tracker.set_tags(run_id, {vocab.TAG_RUN_KEY: keys[seed]})
    result = runner.invoke(app, ["plan", str(spec), "--design", "--json", "--workdir", str(root)])
    assert result.exit_code == 0, result.output
    assert "(2 seed df)" in json.loads(result.stdout)["assumptions"]["source"]
