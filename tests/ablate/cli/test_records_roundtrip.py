"""A study continued on another machine: trained in work directory A, exported as run records,
imported into a fresh work directory B (real MetaWorld, real Ray, real MLflow on sqlite).

- the whole study moved: `ablate run` in B trains nothing, and B's report is A's;
- half of it moved: B trains the rest, and B's report is the report of the whole study in A.
"""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml
from typer.testing import CliRunner

from ablate.cli import app
from ablate.execution.scheduler import run_study
from ablate.plan.runs import plan
from ablate.report.build import ReportOptions, make_report
from ablate.spec.loading import load_spec
from ablate.tracking.mlflow_reader import MlflowReader
from ablate.workdir import Workdir
from tests.ablate.conftest import tiny_study

pytestmark = [pytest.mark.ray, pytest.mark.sim]

TABLES = ("per_task.md", "per_task.csv", "per_task.tex", "summary.md", "summary.csv")
OPTIONS = ReportOptions(reps=200, formats=("md", "csv", "tex"))
runner = CliRunner()


def _spec(**changes) -> dict:
    body = tiny_study(name="moved", seeds=[0], **changes)
    body["train"] = {**body["train"], "epochs": 2}
    return body


def _workdir(root: Path, demo_cache: Path) -> Workdir:
    root.mkdir(parents=True)
    (root / "data").symlink_to(demo_cache, target_is_directory=True)
    return Workdir.resolve(root)


@pytest.fixture(scope="module")
def trained_a(tmp_path_factory, fault_armory, demo_cache):
    """(work directory A, the spec path, the report of the whole study made in A)."""
    from tests.ablate._ray import ensure_ray

    base = tmp_path_factory.mktemp("moved")
    spec_path = base / "moved.yaml"
    spec_path.write_text(yaml.safe_dump(_spec(), sort_keys=False))
    spec = load_spec(spec_path)
    wd = _workdir(base / "a", demo_cache)
    ensure_ray(fault_armory.path)
    assert run_study(spec, plan(spec), wd, max_parallel=2).ok
    make_report(str(spec_path), wd.tracking_uri, base / "report-a", OPTIONS)
    return wd, spec_path, base / "report-a"


def _tables(folder: Path) -> dict[str, str]:
    return {name: (folder / name).read_text() for name in TABLES}


def test_a_study_moved_whole_trains_nothing_and_reports_the_same(
    trained_a, tmp_path, demo_cache
) -> None:
    wd_a, spec_path, report_a = trained_a
    records = tmp_path / "records"
    args = ["export", str(spec_path), "--workdir", str(wd_a.root), "--out", str(records)]
    out = runner.invoke(app, [*args, "--checkpoints"])  # a move: the checkpoints travel too
    assert out.exit_code == 0, out.output
    carried = {p.read_bytes() for p in (records / "checkpoints").iterdir()}
    assert len(carried) == 2
    wd_b = _workdir(tmp_path / "b", demo_cache)
    done = runner.invoke(app, ["import", str(records), "--workdir", str(wd_b.root)])
    assert done.exit_code == 0 and "2 run(s) imported" in done.output, done.output
    print(f"ablate import: {done.output.strip()}")
    reader = MlflowReader(wd_b.tracking_uri)
    for rec in reader.runs("moved"):  # B holds A's final checkpoints, byte for byte
        local = reader.checkpoint(rec, tmp_path / "ckpt" / rec.run_key)
        assert local is not None and local.read_bytes() in carried
    spec = load_spec(spec_path)
    outcome = run_study(spec, plan(spec), wd_b, max_parallel=2)
    print(f"ablate run in B: {[(o.run.name, o.status) for o in outcome.outcomes]}")
    assert outcome.ok and outcome.count("finished") == 0 and outcome.count("cached") == 2
    make_report(str(spec_path), wd_b.tracking_uri, tmp_path / "report-b", OPTIONS)
    assert _tables(tmp_path / "report-b") == _tables(report_a)


def test_half_moved_and_the_rest_trained_reports_the_whole_study(
    trained_a, tmp_path, demo_cache
) -> None:
    wd_a, spec_path, report_a = trained_a
    # The half that moves: dp3's run, exported under a spec that plans only it.
    half = tmp_path / "half.yaml"
    body = _spec(variants=[_spec()["variants"][0]], baseline="dp3", method="dp3")
    half.write_text(yaml.safe_dump(body, sort_keys=False))
    records = tmp_path / "records"
    out = runner.invoke(
        app, ["export", str(half), "--workdir", str(wd_a.root), "--out", str(records)]
    )
    assert out.exit_code == 0 and "exported 1 run(s)" in out.output, out.output
    wd_b = _workdir(tmp_path / "b", demo_cache)
    assert runner.invoke(app, ["import", str(records), "--workdir", str(wd_b.root)]).exit_code == 0
    spec = load_spec(spec_path)
    outcome = run_study(spec, plan(spec), wd_b, max_parallel=2)
    by_variant = {o.run.variant: o.status for o in outcome.outcomes}
    print(f"ablate run in B: {by_variant}")
    assert by_variant == {"dp3": "cached", "ours": "finished"}
    make_report(str(spec_path), wd_b.tracking_uri, tmp_path / "report-b", OPTIONS)
    assert _tables(tmp_path / "report-b") == _tables(report_a)
