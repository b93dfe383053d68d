"""An interim report shows its whole spec: every planned variant on its axis, and how far the
plan has come (ablate/report/build.py, scope.py). Real MLflow on sqlite, no training."""

from __future__ import annotations

import csv
import io

import pytest

from ablate.plan.runs import plan
from ablate.report.build import ReportOptions, build_report, write_report
from ablate.report.figures import checkpoint_figure
from ablate.spec.loading import load_spec
from tests.ablate._study_store import write_planned
from tests.ablate.conftest import tiny_study

pytestmark = pytest.mark.fast


def test_never_started_variants_are_empty_columns_and_the_caption_says_interim(
    write_yaml, workdir, tmp_path
) -> None:
    body = tiny_study(name="interim", seeds=[0, 1])
    body["variants"] = [*body["variants"], {"name": "no_gate", "axis": "guidance",
                                            "diff": {"policy": {"trend": {"injection": "none"}}}}]  # fmt: skip
    path = write_yaml("study.yaml", body)
    spec = load_spec(path)
    runs = plan(spec)
    started = [r for r in runs if r.variant == "dp3" or (r.variant == "ours" and r.seed == 0)]
    write_planned(workdir, spec, started, success=0.5)
    report = build_report(workdir.tracking_uri, "interim", ReportOptions(reps=20), hints=None)
    assert list(report.columns)[-1] == "no_gate"  # planned, never started: still shown
    assert report.columns["no_gate"].axis == "guidance"
    caption = report.summary.caption
    assert (
        f"INTERIM: 3 of {len(runs)} planned runs finished ({len(runs) - 3} not started)" in caption
    )
    notes = "\n".join(report.summary.notes)
    assert "no_gate: 2 planned run(s) not started: " in notes
    assert "no_gate: missing" not in notes  # one line per variant, not two
    assert "ours: 1 planned run(s) not started" in notes
    paths = write_report(report, tmp_path, ReportOptions(reps=20, figure=True))
    assert (tmp_path / "ablation.png") in paths
    assert "| no_gate |" in (tmp_path / "summary.md").read_text()
    # INTERIM is on every file, not only in a caption or a figure's metadata: each CSV row says
    # the study is unfinished, and the training-curve figure prints it on the figure itself.
    for name in ("per_task.csv", "summary.csv"):
        rows = list(csv.DictReader(io.StringIO((tmp_path / name).read_text())))
        assert rows and {r["study_status"] for r in rows} == {"interim"}, name
    sections = [(axis, [r.info.label for r in rows]) for axis, rows in report.summary.sections()]
    fig = checkpoint_figure(report.tidy, sections, "curves", note=report.scope.progress())
    shown = [t.get_text() for ax in fig.axes for t in ax.texts]
    assert any(t.startswith("INTERIM: 3 of") for t in shown)


def test_a_finished_plan_is_not_interim(write_yaml, workdir) -> None:
    spec = load_spec(write_yaml("study.yaml", tiny_study(name="whole", seeds=[0])))
    write_planned(workdir, spec, plan(spec), success=0.5)
    report = build_report(workdir.tracking_uri, "whole", ReportOptions(reps=20))
    assert "INTERIM" not in report.summary.caption and report.scope.progress() is None
    assert report.summary.study_status == report.per_task.study_status == "complete"
