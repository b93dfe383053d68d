"""`sweeps:` (ablate/spec/sweeps.py) and `search.sampler: grid`: expansion into named variants on
their own axis, config identity of the run keys, and one clear error per kind of mistake, through
the loader and the command line (fake benchmark: nothing trains, nothing is simulated)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import optuna
import pytest
from typer.testing import CliRunner

from ablate.cli import app
from ablate.plan.runs import plan
from ablate.spec.loading import load_spec
from ablate.spec.models import SpecError
from ablate.spec.search import SearchSpec
from tests.ablate.conftest import fake_study

pytestmark = pytest.mark.fast

runner = CliRunner()
SPECS = Path(__file__).resolve().parents[3] / "specs"
LAMBDA = {"axis": "lambda", "path": "policy.trend.lambda_future", "values": [0.1, 0.3, 1.0]}


def _spec(write_yaml, **changes: Any) -> Path:
    return write_yaml("sweep.yaml", fake_study(name="sweep", seeds=[0], **changes))


def _errors(write_yaml, sweeps: Any) -> list[str]:
    with pytest.raises(SpecError) as e:
        load_spec(_spec(write_yaml, sweeps=sweeps))
    return [str(i) for i in e.value.issues]


def test_a_sweep_is_an_axis_of_named_variants_over_the_base(fake_benchmark, write_yaml) -> None:
    spec = load_spec(_spec(write_yaml, sweeps=[LAMBDA]))
    names = [(v.name, v.axis) for v in spec.variants]
    assert names == [("dp3", "guidance"), ("ours", "guidance"),
                     ("lambda-0.1", "lambda"), ("lambda-0.3", "lambda"), ("lambda-1.0", "lambda")]  # fmt: skip
    assert spec.variants[2].diff.policy == {"trend": {"lambda_future": 0.1}}
    keys = {r.variant: r.run_key for r in plan(spec)}  # per variant (the last task's)
    # 1.0 is the base's default: the same config as ours, so the same run key (trains once).
    assert keys["lambda-1.0"] == keys["ours"]
    assert len({keys["lambda-0.1"], keys["lambda-0.3"], keys["ours"]}) == 3


def test_a_product_of_two_paths_and_list_values(fake_benchmark, write_yaml) -> None:
    product = {"axis": "opt", "product": [{"path": "train.lr", "values": [0.001, 0.003]},
                                          {"path": "train.batch_size", "values": [4, 8]}]}  # fmt: skip
    dims = {"axis": "dims", "path": "policy.unet.down_dims", "values": [[16, 32], [8, 16]]}
    spec = load_spec(_spec(write_yaml, sweeps=[product, dims]))
    names = [v.name for v in spec.variants if v.axis in ("opt", "dims")]
    assert names == ["opt-0.001-4", "opt-0.001-8", "opt-0.003-4", "opt-0.003-8",
                     "dims-16x32", "dims-8x16"]  # fmt: skip
    by = {v.name: v for v in spec.variants}
    assert by["opt-0.003-8"].diff.train == {"lr": 0.003, "batch_size": 8}
    keys = {r.variant: r.run_key for r in plan(spec)}
    assert keys["dims-16x32"] == keys["ours"]  # the base's down_dims: the base's key


def test_sweep_mistakes_name_file_key_path_and_value(fake_benchmark, write_yaml) -> None:
    (bad,) = _errors(write_yaml, [{**LAMBDA, "path": "policy.trend.lambda_futur"}])
    assert "sweep.yaml: sweeps[0].path: policy.trend has no key 'lambda_futur'" in bad
    assert "did you mean lambda_future?" in bad and "(got 'policy.trend.lambda_futur')" in bad
    refused = _errors(write_yaml, [{**LAMBDA, "values": [0.1, -1.0, {"a": 1}]}])
    assert refused[0].endswith(
        "sweep.yaml: sweeps[0].values[1]: policy.trend.lambda_future refuses it: Input should "
        "be greater than or equal to 0 (got -1.0)"
    )
    assert "sweeps[0].values[2]: a sweep value must be a scalar" in refused[1]
    (section,) = _errors(write_yaml, [{**LAMBDA, "path": "policy.trend"}])
    assert "sweeps[0].path: policy.trend is a section" in section
    (auto,) = _errors(write_yaml, [{**LAMBDA, "path": "train.seed"}])
    assert "sweeps[0].path: cannot be swept: set per run from `seeds`" in auto
    raw = fake_study(name="sweep", seeds=[0], sweeps=[LAMBDA])
    raw["variants"] = [*raw["variants"], {"name": "lambda-0.3", "axis": "x"}]
    with pytest.raises(SpecError, match=r"sweeps\[0\]\.axis: makes variant 'lambda-0.3', "
                                        r"already the name of variants\[2\]"):  # fmt: skip
        load_spec(write_yaml("clash.yaml", raw))
    (form,) = _errors(write_yaml, [{"axis": "lambda"}])
    assert "sweeps[0]: give either `path:` and `values:`, or `product:`" in form


def test_plan_shows_a_sweep_and_a_bad_one_exits_2(fake_benchmark, write_yaml, tmp_path) -> None:
    spec = _spec(write_yaml, sweeps=[LAMBDA])
    wd = ["--workdir", str(tmp_path / "wd")]
    result = runner.invoke(app, ["plan", str(spec), *wd, "--json"])
    assert result.exit_code == 0, result.output
    rows = json.loads(result.stdout)
    sweep = [r for r in rows if r["axis"] == "lambda"]
    assert [r["variant"] for r in sweep] == ["lambda-0.1"] * 2 + ["lambda-0.3"] * 2 + [
        "lambda-1.0"
    ] * 2
    ours = {r["task"]: r["run_key"] for r in rows if r["variant"] == "ours"}
    assert {r["task"]: r["run_key"] for r in sweep if r["variant"] == "lambda-1.0"} == ours
    # --set reaches the sweep before it expands (and is named as the value's origin).
    result = runner.invoke(app, ["plan", str(spec), *wd, "--set", "sweeps[0].values=[-2]"])
    assert result.exit_code == 2
    assert "--set: sweeps[0].values[0]: policy.trend.lambda_future refuses it" in result.output
    assert "Traceback" not in result.output


def test_adding_a_sweep_keeps_every_shipped_specs_run_keys() -> None:
    """A sweep only appends variants: every shipped spec loads with the same base, protocol and
    variants before them, so the same run keys (ablate.plan.runs hashes only those; planned
    once in tests/ablate/plan/test_diff.py for the sweep's own key)."""
    sweep = "sweeps=[{axis: sweep, path: train.lr, values: [0.000123]}]"
    for path in sorted(SPECS.glob("*.yaml")):
        before, after = load_spec(path), load_spec(path, [sweep])
        assert after.model_dump(exclude={"variants"}) == before.model_dump(exclude={"variants"})
        assert after.variants[:-1] == before.variants, path
        assert after.variants[-1].name == "sweep-0.000123", path


# ---------------------------------------------------------------- search.sampler: grid
GRID_SPACE = {
    "policy.trend.lambda_future": {"type": "float", "low": 0.5, "high": 1.5, "step": 0.5},
    "policy.trend.offsets": {"type": "categorical", "choices": [[2, 4], [4, 8]]},
    "policy.trend.latent_dim": {"type": "int", "low": 16, "high": 32, "step": 16},
}


def test_grid_sampling_visits_every_point_once() -> None:
    search = SearchSpec.model_validate(
        {"sampler": {"name": "grid"}, "space": GRID_SPACE, "trials": 50}
    )
    assert search.grid_points() == 3 * 2 * 2
    assert search.grid()["policy.trend.lambda_future"] == [0.5, 1.0, 1.5]
    from ablate.spec.search import suggest

    study = optuna.create_study(sampler=search.make_sampler())
    points = []
    for _ in range(12):
        trial = study.ask()
        point = suggest(trial, search.space)
        points.append(json.dumps(point, sort_keys=True))
        study.tell(trial, 0.0)
    assert len(set(points)) == 12


def test_grid_over_a_continuous_range_is_refused(fake_benchmark, write_yaml, tmp_path) -> None:
    space = {**GRID_SPACE, "policy.trend.gate_bias": {"type": "float", "low": -4, "high": -1}}
    body = fake_study(
        name="grid", seeds=[0], baseline="ours",
        search={"base_variant": "ours", "sampler": {"name": "grid"}, "space": space},
    )  # fmt: skip
    spec = write_yaml("grid.yaml", body)
    result = runner.invoke(app, ["tune", str(spec), "--workdir", str(tmp_path / "wd")])
    assert result.exit_code == 2, result.output
    assert (
        "grid.yaml: search.space: sampler grid: policy.trend.gate_bias is a continuous range "
        "(-4.0 to -1.0) without listed values" in result.output
    )
    assert not (tmp_path / "wd").exists()  # refused before anything is written
