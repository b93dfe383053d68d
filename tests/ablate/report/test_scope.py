"""A report is exactly its spec (ablate/report/scope.py): real MLflow on sqlite, real run keys.

The finished "old" study is written by the Tracker from the old spec's real plan (no training);
the edited spec's part that is run goes through run_study and Ray, one tiny MetaWorld run.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from mlflow.tracking import MlflowClient
from typer.testing import CliRunner

from ablate import vocab
from ablate.cli import app
from ablate.execution.scheduler import run_study
from ablate.plan.runs import plan
from ablate.report.build import ReportOptions, build_report, make_report
from ablate.spec.loading import dump_spec, load_recorded_spec, load_spec
from tests.ablate._study_store import write_planned
from tests.ablate.conftest import tiny_study

pytestmark = [pytest.mark.ray, pytest.mark.sim]

TASK = "drawer-open-v3"


def _report(spec_or_study: str, uri: str, out: Path) -> tuple[dict, str, list[str]]:
    """(provenance, per_task.md, per_task.csv header) of one report."""
    make_report(spec_or_study, uri, out, ReportOptions(reps=50, formats=("md", "csv")))
    provenance = json.loads((out / "provenance.json").read_text())
    header = (out / "per_task.csv").read_text().splitlines()[0].split(",")
    return provenance, (out / "per_task.md").read_text(), header


def test_recorded_spec_plans_the_keys_it_was_run_with() -> None:
    """The parent's spec.yaml spells out fields a spec may not set; reloaded, it plans the same
    run keys as the file it came from (every shipped spec)."""
    root = Path(__file__).resolve().parents[3] / "specs"
    for path in ("quickstart.yaml", "main.yaml", "act_small.yaml", "tune_trend.yaml"):
        spec = load_spec(root / path)
        again = load_recorded_spec(dump_spec(spec))
        assert vocab.spec_digest(again) == vocab.spec_digest(spec), path
        assert [r.run_key for r in plan(again)] == [r.run_key for r in plan(spec)], path


def test_report_after_an_edited_spec_has_only_the_new_plan(
    ray_cluster, write_yaml, workdir, tmp_path
) -> None:
    old = load_spec(write_yaml("old.yaml", tiny_study(name="edited")))
    old_runs = plan(old)
    assert len(old_runs) == 4  # dp3, ours x seeds 0, 1
    write_planned(workdir, old, old_runs, success=1.0)
    # The edit: another learning rate (every run key changes) and seed 1 dropped.
    body = tiny_study(name="edited", seeds=[0])
    body["train"] = {**body["train"], "lr": 3.0e-4}
    new_path = write_yaml("study.yaml", body)
    new = load_spec(new_path)
    new_runs = plan(new)
    old_keys = {r.run_key for r in old_runs}
    assert len(new_runs) == 2 and old_keys.isdisjoint(r.run_key for r in new_runs)
    dp3 = next(r for r in new_runs if r.variant == "dp3")
    ours = next(r for r in new_runs if r.variant == "ours")
    # Part of the new plan: dp3 trains, ours is never started.
    assert run_study(new, [dp3], workdir, max_parallel=1).ok
    uri = workdir.tracking_uri

    prov, md, header = _report(str(new_path), uri, tmp_path / "new")
    assert header[:4] == ["category", "task", "dp3", "ours"]  # ours: planned, an empty column
    assert prov["run_keys"] == [dp3.run_key]
    assert prov["left_out_runs"] == {"count": 4, "keys": sorted(old_keys)}
    assert prov["missing_runs"] == [
        {"variant": "ours", "axis": "guidance", "task": TASK, "seed": 0,
         "run_key": ours.run_key, "status": "absent"}
    ]  # fmt: skip
    assert prov["spec"]["matches_run"] is True and prov["spec"]["plan"] == "spec"
    assert prov["design"]["seeds"] == [0]
    assert f"Configuration: the planned runs of {new_path}" in md
    assert (
        "4 runs of another configuration of this study left out; "
        "`ablate report edited --all-configs` shows them" in md
    )
    assert f"ours: 1 planned run(s) not started: {TASK} seed 0" in md
    assert "seeds: 1;" in md
    assert "INTERIM: 1 of 2 planned runs finished (1 not started)" in md

    # By study name: the spec the latest `ablate run` recorded, the same plan, said so.
    prov, md, _ = _report("edited", uri, tmp_path / "by-name")
    assert prov["run_keys"] == [dp3.run_key] and prov["left_out_runs"]["count"] == 4
    assert prov["spec"]["plan"] == "recorded" and prov["spec"]["matches_run"] is True
    assert "Configuration: the spec recorded at the study's latest `ablate run`" in md

    # The old spec's report stands on the old runs, and does not match the latest run.
    prov, md, header = _report(str(write_yaml.path("old.yaml")), uri, tmp_path / "old")
    assert set(prov["run_keys"]) == old_keys and header[2:4] == ["dp3", "ours"]
    assert prov["left_out_runs"] == {"count": 1, "keys": [dp3.run_key]}
    assert prov["spec"]["matches_run"] is False
    assert "1 run of another configuration of this study left out" in md

    # --all-configs: every configuration of the study, each its own column, never pooled: the
    # old dp3 runs are a column of their own beside the new dp3, named by configuration key.
    out = tmp_path / "all"
    args = ["report", "edited", "--all-configs", "--workdir", str(workdir.root), "--out", str(out)]
    res = CliRunner().invoke(app, [*args, "--format", "md,csv"])
    assert res.exit_code == 0, res.output
    prov = json.loads((out / "provenance.json").read_text())
    shown = set(prov["run_keys"])
    assert shown == old_keys | {dp3.run_key}  # nothing replaced, nothing dropped
    assert prov["spec"]["matches_run"] is False and prov["left_out_runs"]["count"] == 0
    md = (out / "per_task.md").read_text()
    header = (out / "per_task.csv").read_text().splitlines()[0].split(",")
    other = [h for h in header if h.startswith("dp3 @") and " " not in h.removeprefix("dp3 @")]
    assert len(other) == 1 and "dp3" in header and "ours" in header
    assert "every configuration of this study (--all-configs)" in md
    assert f"column {other[0]} is another configuration of dp3 (train.lr: 0.0003 -> 0.0001)" in md
    assert "4 of the run keys shown are not in the plan of the spec recorded" in md
    # The new dp3 stands alone on seed 0; the old configuration keeps its two seeds.
    summary = (out / "summary.csv").read_text().splitlines()
    seeds = {row.split(",")[2]: row.split(",")[7] for row in summary[1:]}
    assert seeds["dp3"] == "1" and seeds[other[0]] == "2" and seeds["ours"] == "2"


def test_old_store_without_a_recorded_spec_is_reported_whole(write_yaml, workdir) -> None:
    """A parent run without spec.yaml (written before specs were recorded): every run, said so."""
    spec = load_spec(write_yaml("s.yaml", tiny_study(name="legacy", seeds=[0])))
    write_planned(workdir, spec, plan(spec), success=1.0)
    uri = workdir.tracking_uri
    client = MlflowClient(uri)
    info = build_report(uri, "legacy", ReportOptions(reps=20)).info
    artifacts = Path(client.get_run(info.parent_run_id).info.artifact_uri.removeprefix("file://"))
    (artifacts / vocab.ARTIFACT_SPEC).unlink()
    rep = build_report(uri, "legacy", ReportOptions(reps=20))
    assert rep.scope is not None and rep.scope.source == "all"
    assert list(rep.columns) == ["dp3", "ours"]
    assert "all runs of the study (no spec recorded on its parent run)" in rep.per_task.caption
