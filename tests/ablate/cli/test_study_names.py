"""A study's name in place of its spec file (ablate/tracking/studies.py), `ablate diff`, the
report's changes table and `search.sampler: grid` through `ablate tune`, on real MLflow (sqlite)
and real Optuna storage. The studies are written by the Tracker from their real plans
(tests/ablate/_study_store.py) on the in-process fake benchmark: nothing trains."""

from __future__ import annotations

import json
from typing import Any

import pytest
import yaml
from typer.testing import CliRunner

from ablate.cli import app
from ablate.execution.outcome import Outcome
from ablate.execution.scheduler import StudyOutcome
from ablate.plan.runs import plan
from ablate.spec.loading import load_spec
from ablate.workdir import Workdir
from tests.ablate._study_store import write_planned
from tests.ablate.conftest import fake_study

# No simulator, Ray, subprocess or browser; not in the fast tier: each test creates a store.
pytestmark: list[pytest.MarkDecorator] = []

runner = CliRunner()
NOTE = "study named: the spec recorded at its latest invocation"
SWEEP = {"axis": "lambda", "path": "policy.trend.lambda_future", "values": [0.1, 1.0]}


@pytest.fixture(scope="module")
def study_store(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    """A finished study `named` (dp3, ours and a two-value sweep on one task), written once for
    the module from its spec file's plan."""
    from core_policy.envs import benchmark_names, register_benchmark
    from tests.ablate.conftest import _FakeBenchmark

    if "fake" not in benchmark_names():
        register_benchmark("fake", _FakeBenchmark)
    root = tmp_path_factory.mktemp("named")
    body = fake_study(name="named", seeds=[0], tasks=["reach-v3"], sweeps=[SWEEP])
    (root / "named.yaml").write_text(yaml.safe_dump(body))
    spec = load_spec(root / "named.yaml")
    runs = plan(spec)
    workdir = Workdir.resolve(root / "wd")
    write_planned(workdir, spec, runs, success=0.5)
    return {"wd": ["--workdir", str(workdir.root)], "runs": runs}


@pytest.fixture
def finished(study_store, fake_benchmark, tmp_path, monkeypatch) -> dict[str, Any]:
    """The study, from a folder of this test's own without its spec file."""
    monkeypatch.chdir(tmp_path)
    return {**study_store, "folder": tmp_path}


def _ok(args: list[str]) -> Any:
    result = runner.invoke(app, args)
    assert result.exit_code == 0, result.output
    return result


def test_plan_run_status_report_and_diff_take_a_study_name(finished) -> None:
    wd, runs = finished["wd"], finished["runs"]
    result = _ok(["plan", "named", *wd, "--json"])
    assert result.stderr.splitlines()[0].startswith(NOTE)  # the first line says so
    rows = json.loads(result.stdout)  # stdout stays JSON
    assert [r["run_key"] for r in rows] == [r.run_key for r in runs]
    assert {r["status"] for r in rows} == {"finished"}

    result = _ok(["run", "named", *wd, "--no-progress"])
    assert result.output.splitlines()[0].startswith(NOTE)
    assert f"0 trained, {len(runs)} cached, 0 failed" in result.output

    result = _ok(["status", "named", *wd, "--json"])
    assert result.stderr.splitlines()[0].startswith(NOTE)

    out = finished["folder"] / "report"
    result = _ok(["report", "named", *wd, "--out", str(out), "--format", "md,csv"])
    assert result.output.splitlines()[0].startswith(NOTE)
    changes = (out / "changes.md").read_text()
    assert "What each variant changes vs the method (ours)" in changes
    assert "| dp3 | guidance | `policy.trend.enabled`: true → false |" in changes
    assert "| lambda-0.1 | lambda | `policy.trend.lambda_future`: 1.0 → 0.1 | 0 |" in changes
    assert "| lambda-1.0 | lambda | nothing: the same configuration (same run keys) | 0 |" in (
        changes
    )
    assert "policy.trend.enabled,true,false" in (out / "changes.csv").read_text()
    assert "lambda-0.1" in (out / "summary.md").read_text()  # reported like any axis

    result = _ok(["diff", "named", "ours", "lambda-0.1", *wd])
    assert result.stderr.splitlines()[0].startswith(NOTE)
    assert "policy.trend.lambda_future" in result.stdout and "0.1" in result.stdout
    assert "parameters: ours" in result.stdout and "(+0, +0.0%)" in result.stdout


def test_a_name_that_is_both_a_file_and_a_study_is_refused(finished) -> None:
    (finished["folder"] / "named").write_text("name: named\n")
    for command in (["plan"], ["run"], ["status"], ["report"], ["ui"], ["diff"]):
        extra = ["dp3", "ours"] if command == ["diff"] else []
        result = runner.invoke(app, [*command, "named", *extra, *finished["wd"]])
        assert result.exit_code == 2, (command, result.output)
        text = " ".join(result.output.split())  # rich may wrap a long line
        assert f"'named' is both a file ({finished['folder'] / 'named'})" in text, command
        assert "and a study in the tracking store sqlite:///" in text, command
        assert "Traceback" not in text
    # ./named is the file (here: no spec, so a spec error about that file).
    result = runner.invoke(app, ["plan", "./named", *finished["wd"]])
    assert result.exit_code == 2 and "named: " in result.output and "both" not in result.output


def test_a_name_that_is_neither_lists_the_studies(finished) -> None:
    result = runner.invoke(app, ["plan", "nosuch", *finished["wd"]])
    assert result.exit_code == 2
    text = " ".join(result.output.split())
    assert "'nosuch' is no spec file and no study in the tracking store" in text
    assert "(studies: named)" in text


def test_diff_of_two_variants(fake_benchmark, write_yaml, tmp_path) -> None:
    spec = write_yaml("d.yaml", fake_study(name="d", seeds=[0], sweeps=[SWEEP]))
    wd = ["--workdir", str(tmp_path / "wd")]
    result = _ok(["diff", str(spec), "dp3", "lambda-0.1", *wd, "--json"])
    data = json.loads(result.stdout)
    assert data["changes"] == [
        {"key": "policy.trend.enabled", "a": False, "b": True},
        {"key": "policy.trend.lambda_future", "a": 1.0, "b": 0.1},
    ]
    assert data["params"]["delta"] == data["params"]["b"] - data["params"]["a"] > 0
    result = _ok(["diff", str(spec), "ours", "lambda-1.0", *wd])
    assert "lambda-1.0 and ours resolve to the same configuration" in result.stdout
    result = runner.invoke(app, ["diff", str(spec), "ours", "lambda-0.2", *wd])
    assert result.exit_code == 2
    assert "no variant 'lambda-0.2' in this spec" in result.output
    assert "did you mean lambda-0.1" in result.output
    assert not (tmp_path / "wd").exists()  # diff reads, never writes


def test_tune_with_a_grid_tries_every_point_once(
    fake_benchmark, write_yaml, workdir, monkeypatch
) -> None:
    """The real Optuna loop of `ablate tune`, its trials' runs written as finished (no
    training): --trials 20 over a 2 x 2 grid stops after the 4 points, each tried once."""
    space = {
        "policy.trend.lambda_future": {"type": "float", "low": 0.5, "high": 1.0, "step": 0.5},
        "policy.trend.offsets": {"type": "categorical", "choices": [[2, 4], [4, 8]]},
    }
    body = fake_study(
        name="grid", seeds=[0], tasks=["reach-v3"], baseline="ours",
        search={"base_variant": "ours", "sampler": {"name": "grid"}, "space": space,
                "pruner": {"name": "none"}},
    )  # fmt: skip
    spec = write_yaml("grid.yaml", body)

    def finish(tspec, runs, wd, **_: Any) -> StudyOutcome:
        by_value: dict[float, list] = {}  # success grows with lambda_future: a known best
        for run in runs:
            by_value.setdefault(run.policy.trend.lambda_future, []).append(run)
        for value, same in by_value.items():
            write_planned(wd, tspec, same, success=value / 2)
        return StudyOutcome([Outcome(r, "finished") for r in runs])

    monkeypatch.setattr("ablate.tune.run_study", finish)
    args = ["tune", str(spec), "--workdir", str(workdir.root), "--no-progress"]
    result = _ok([*args, "--trials", "20", "--max-parallel", "4"])
    rows = [line.split() for line in result.stdout.splitlines() if "COMPLETE" in line]
    assert len(rows) == 4
    points = {(r[3], " ".join(r[4:]).strip("│ ")) for r in rows}
    assert len(points) == 4  # every point of the grid, once
    best = _ok([*args, "--best"]).stdout
    assert "lambda_future: 1.0" in best
