"""The cost estimate of `ablate plan --design`: its structure and monotonicity (more seeds cost
more, cached runs cost nothing, more nodes cost less wall time), the throughput it reads from
finished runs, and a tiny calibrated spec end to end. No assertion on how fast anything is."""

from __future__ import annotations

import json
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import pytest
from typer.testing import CliRunner

from ablate.cli import app
from ablate.design.cost import (
    Cluster,
    Rates,
    RunWork,
    estimate,
    makespan,
    min_detectable_pp,
    smallest,
    with_episodes,
    with_seeds,
)
from ablate.design.power import Assumptions, Design
from tests.ablate.conftest import tiny_study

runner = CliRunner()

# Test tiers (tests/conftest.py): the estimator's arithmetic is fast; a calibration builds the
# benchmark's environments (sim; the first MetaWorld import in a process also runs glfw's
# library probe, a subprocess), once per fresh cache.


def _work(key: str, shape: str = "a", **changes: object) -> RunWork:
    base = RunWork(
        run_key=key, slot=f"{shape}/mixed", shape=shape, eval_shape=f"e{shape}", cpus=1.0,
        threads=1, train_steps=1000, eval_units=3 * 2, episodes=20, n_envs=10,
        cycles_per_batch=42,
    )  # fmt: skip
    return replace(base, **changes)


RATES = Rates(train={"a": 0.2, "b": 0.3}, eval={"ea": 0.01, "eb": 0.012})


def _study(seeds: int = 3, cached: int = 0) -> list[RunWork]:
    works = [_work(f"{v}{s}", v) for v in ("a", "b") for s in range(seeds)]
    return [replace(w, cached=i < cached) for i, w in enumerate(works)]


@pytest.mark.fast
def test_a_run_costs_its_steps_and_cycles() -> None:
    w = _work("k")
    assert w.slot_cycles == 6 * 2 * 42 * 10  # two lockstep batches of 10 envs per evaluation
    one = estimate([w], RATES, Cluster(cores=2))
    assert one.train_s == pytest.approx(1000 * 0.2)
    assert one.eval_s == pytest.approx(w.slot_cycles * 0.01)
    assert one.wall_s == pytest.approx(one.train_s + one.eval_s) == one.cpu_s
    # Two threads halve the training part (rates are thread-seconds), not the evaluation part.
    two = estimate([replace(w, cpus=2.0, threads=2)], RATES, Cluster(cores=2))
    assert two.train_s == pytest.approx(one.train_s / 2) and two.eval_s == one.eval_s
    assert two.cpu_s == pytest.approx(2 * two.wall_s)


@pytest.mark.fast
def test_more_seeds_cost_more_cached_runs_nothing_more_nodes_less_wall() -> None:
    here = Cluster(cores=2)
    base = estimate(_study(3), RATES, here)
    more = estimate(_study(6), RATES, here)
    assert more.cpu_s > base.cpu_s and more.wall_s > base.wall_s and more.runs == 12
    cached = estimate(_study(3, cached=2), RATES, here)
    assert cached.runs == 4 and cached.cached == 2 and cached.cpu_s < base.cpu_s
    assert estimate(_study(3, cached=6), RATES, here).wall_s == 0.0
    nodes = [estimate(_study(6), RATES, Cluster(cores=2, nodes=n)) for n in (1, 2, 4)]
    assert nodes[0].wall_s > nodes[1].wall_s > nodes[2].wall_s
    assert {round(e.cpu_s or 0, 6) for e in nodes} == {round(more.cpu_s or 0, 6)}
    assert [e.slots for e in nodes] == [2, 4, 8]
    # A run holding both cores leaves one slot per node.
    assert estimate([replace(w, cpus=2.0) for w in _study(3)], RATES, here).slots == 1


@pytest.mark.fast
def test_runs_sharing_a_key_train_once_and_missing_rates_are_unknown() -> None:
    shared = [_work("same", shape="a"), replace(_work("same", shape="a"), slot="other/mixed")]
    assert estimate(shared, RATES, Cluster(2)).runs == 1
    unknown = estimate([_work("k", shape="gpu")], RATES, Cluster(2))
    assert unknown.wall_s is None and unknown.missing == ("gpu",)


@pytest.mark.fast
def test_scaled_designs_keep_cached_seeds_and_retrain_new_protocols() -> None:
    works = _study(3, cached=6)
    five = with_seeds(works, 5)
    assert len(five) == 10 and sum(w.cached for w in five) == 6
    assert len({w.run_key for w in five}) == 10
    assert with_seeds(works, 2) == [w for w in works if w.run_key[1] in "01"]
    more = with_episodes(works, 40)
    assert not any(w.cached for w in more) and all(w.episodes == 40 for w in more)
    assert more[0].slot_cycles == 2 * works[0].slot_cycles


@pytest.mark.fast
def test_makespan_is_list_scheduling_longest_first() -> None:
    assert makespan([2, 2, 2, 3, 3], 2) == 7  # 3+2+2 | 3+2, as the driver does (not 6)
    assert makespan([5, 1, 1], 3) == 5 and makespan([], 2) == 0.0


@pytest.mark.fast
def test_smallest_design_inverts_the_power_model() -> None:
    a = Assumptions()
    design = Design(tasks=6, seeds=3, episodes=20, training="mixed", checkpoint="last")
    seeds = smallest(design, a, 10.0, "seeds", 100)
    assert seeds is not None and seeds > 3
    assert min_detectable_pp(replace(design, seeds=seeds), a) <= 10.0
    assert min_detectable_pp(replace(design, seeds=seeds - 1), a) > 10.0
    # Mixed training: one seed effect serves every task, so episodes cannot buy a small effect.
    assert smallest(design, a, 10.0, "episodes", 10_000) is None
    per_task = replace(design, training="per_task")
    episodes = smallest(per_task, a, 10.0, "episodes", 10_000)
    assert episodes is not None and episodes > 20
    assert min_detectable_pp(replace(per_task, episodes=episodes), a) <= 10.0
    assert smallest(design, a, 1000.0, "seeds", 100) == 1


@pytest.fixture
def calibration_cache(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """A fresh per-machine cache: the calibration runs, once."""
    monkeypatch.setenv("ABLATE_CACHE_DIR", str(tmp_path / "cache"))
    return tmp_path / "cache"


@pytest.mark.sim
@pytest.mark.subprocess
def test_tiny_spec_calibrates_once_and_estimates(
    write_yaml, tmp_path: Path, calibration_cache: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from ablate.design import calibrate
    from ablate.design.power import design_report
    from ablate.design.throughput import study_cost
    from ablate.plan.runs import plan
    from ablate.spec.loading import load_spec

    spec = load_spec(write_yaml("t.yaml", tiny_study()))
    runs = plan(spec)
    report = design_report(spec)
    notes: list[str] = []

    def cost(finished: set[str], nodes: int | None = 2, effect: float | None = None):
        return study_cost(
            spec, runs, tmp_path / "data", finished, [], report.design, report.assumptions,
            effect, nodes, note=notes.append,
        )  # fmt: skip

    fresh = cost(set())
    assert len(notes) == 1 and "calibrating" in notes[0]
    assert "calibrated on this machine (2 shape(s)" in fresh.throughput
    here, on = fresh.current.here, fresh.current.on_nodes
    assert here.runs == 4 and here.wall_s and here.cpu_s and here.train_s and here.eval_s
    assert on is not None and on.wall_s is not None and on.wall_s < here.wall_s
    assert list(calibration_cache.glob("ablate/cost-*.json"))

    def refuse(*args: object, **kwargs: object) -> float:
        raise AssertionError("calibrated twice")

    for name in ("train_step_seconds", "predict_seconds", "env_step_seconds"):
        monkeypatch.setattr(calibrate, name, refuse)
    again = cost({runs[0].run_key})  # from the cache, with one run finished
    assert len(notes) == 1
    assert again.current.here.runs == 3 and again.current.here.cached == 1
    assert again.current.here.cpu_s < here.cpu_s
    resolved = cost(set(), effect=30.0)
    seeds = resolved.by_seeds
    assert seeds is not None and seeds.seeds > 2 and seeds.here.cpu_s > here.cpu_s
    assert resolved.by_episodes is not None and resolved.by_episodes.episodes > 1
    text = "\n".join(resolved.lines())
    assert f"a 30 pp effect needs {seeds.seeds} seed(s)" in text and "on 2 nodes" in text


@pytest.mark.fast
def test_finished_runs_measure_their_shape(write_yaml, tmp_path: Path) -> None:
    """A finished run's logged seconds over the steps its own config implies; its params (the
    flattened identity) rebuild that config."""
    from ablate.design.power import design_report
    from ablate.design.throughput import study_cost
    from ablate.design.workload import MeasuredRun, measured_work, planned_work
    from ablate.plan.runs import plan
    from ablate.spec.loading import load_spec
    from ablate.tracking.reader import flatten
    from ablate.tracking.timings import unflatten

    spec = load_spec(write_yaml("t.yaml", tiny_study()))
    runs = plan(spec)
    identity = unflatten(flatten(runs[0].identity()))
    m = MeasuredRun(runs[0].run_key, identity, train_s=120.0, eval_s=30.0, cpus=1.0)
    planned = planned_work(runs, tmp_path, set())
    assert planned is not None
    rebuilt = measured_work(m, tmp_path, {})
    assert rebuilt is not None and rebuilt.work == replace(planned[0].work, slot="", cached=True)
    report = design_report(spec)
    ours = runs[2]  # plan order: variant, then seed
    assert (runs[0].variant, ours.variant) == ("dp3", "ours")
    measured = [m, replace(m, run_key=ours.run_key, identity=unflatten(flatten(ours.identity())))]
    cost = study_cost(
        spec, runs, tmp_path, set(), measured, report.design, report.assumptions, None, None
    )
    w = planned[0].work
    assert "measured on 2 finished run(s)" in cost.throughput
    assert "calibrated" not in cost.throughput  # dp3 and ours both measured
    assert cost.current.here.train_s == pytest.approx(4 * 120.0)
    assert cost.current.here.eval_s == pytest.approx(4 * 30.0)
    assert w.train_steps > 0


@pytest.mark.sim
@pytest.mark.subprocess
def test_cli_design_nodes_json_keys(write_yaml, tmp_path: Path, calibration_cache: Path) -> None:
    spec = write_yaml("s.yaml", tiny_study())
    wd = ["--workdir", str(tmp_path / "wd")]
    out = runner.invoke(app, ["plan", str(spec), "--design", "--nodes", "2", "--json", *wd])
    assert out.exit_code == 0, out.output
    data = json.loads(out.stdout)
    assert {"estimated_wall_s", "estimated_cpu_s", "estimated_wall_s_on_nodes", "cost"} <= set(data)
    assert data["estimated_cpu_s"] >= data["estimated_wall_s"] > data["estimated_wall_s_on_nodes"]
    assert data["cost"]["nodes"] == 2 and data["cost"]["here"]["runs_to_train"] == 4
    assert "min_detectable_effect_pp" in data  # the power report is still there
    text = runner.invoke(app, ["plan", str(spec), "--design", "--effect", "30", *wd])
    assert text.exit_code == 0, text.output
    assert "estimated cost of study tiny: 4 run(s) to train" in text.output
    assert "a 30 pp effect needs" in text.output
    assert not (tmp_path / "wd" / "mlflow.db").exists()


@pytest.mark.subprocess
def test_a_fresh_work_directory_reads_no_store(tmp_path: Path) -> None:
    code = (
        "import sys; from ablate.workdir import Workdir; "
        "from ablate.tracking.timings import finished_runs; "
        f"print(finished_runs(Workdir.resolve({str(tmp_path)!r})), 'mlflow' in sys.modules)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "(set(), []) False"
