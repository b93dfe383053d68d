"""Golden tests of the tables on a hand-made results table, and `ablate report` end to end."""

from __future__ import annotations

import csv
import io

import pandas as pd
import pytest
import typer
from mlflow.tracking import MlflowClient
from typer.testing import CliRunner

from ablate.cli_report import import_results, report
from ablate.formatting import fmt_number
from ablate.report import ReportError, ReportOptions, build_report, make_report
from ablate.report_figures import ablation_figure, checkpoint_figure, save
from ablate.report_tables import build_per_task_table, per_task_csv, per_task_markdown
from tests.ablate._study_store import StudyWriter, store_uri

CATS = {"t1": "A", "t2": "A", "t3": "A", "t4": "A", "t5": "B"}
COLUMNS = ["dp3", "ours", "ref (published)"]


def hand_made() -> pd.DataFrame:
    """dp3: 3 seeds everywhere; ours: t4 has 2 seeds, t5 missing; ref: one published value."""
    rows = []

    def add(label, task, values):
        rows.extend(
            {"label": label, "task": task, "seed": s, "success": v / 100}
            for s, v in enumerate(values)
        )

    for task, v in zip(CATS, [35, 3, 88, 67, 10], strict=True):
        add("ref (published)", task, [v])
    for task, vals in {
        "t1": [40, 50, 45],
        "t2": [10, 10, 10],
        "t3": [80, 90, 85],
        "t4": [60, 60, 60],
        "t5": [20, 30, 25],
    }.items():
        add("dp3", task, vals)
    for task, vals in {
        "t1": [50, 50, 50],
        "t2": [5, 5, 5],
        "t3": [88, 88, 88],
        "t4": [70, 80],
    }.items():
        add("ours", task, vals)
    return pd.DataFrame(rows)


GOLDEN_MD = """\
**Table.** CAP

| Task | dp3 | ours | ref (published) |
|:--|--:|--:|--:|
| ***A (4 tasks)*** | | | |
| t1 | 45.0 ± 5.0 | **50.0 ± 0.0** | 35.0 |
| t2 | **10.0 ± 0.0** | 5.0 ± 0.0 | 3.0 |
| t3 | 85.0 ± 5.0 | **88.0 ± 0.0** | **88.0** |
| t4 | 60.0 ± 0.0 | **75.0 ± 7.1**† | 67.0 |
| *Category Avg.* | 50.0 ± 2.5 | **54.5 ± 1.8**† | 48.3 |
| ***B (1 task)*** | | | |
| t5 | **25.0 ± 5.0** | – | 10.0 |
| *Category Avg.* | **25.0 ± 5.0** | – | 10.0 |
| **Overall Average** | **45.0 ± 3.0** | 54.5 ± 1.8† | 40.6 |
"""

GOLDEN_CSV = """\
category,task,dp3,ours,ref (published)
A,t1,45,50,35
A,t2,10,5,3
A,t3,85,88,88
A,t4,60,75,67
A,Category Avg.,50,54.5,48.25
B,t5,25,,10
B,Category Avg.,25,,10
Overall,Overall Average,45,54.5,40.6
"""


def test_per_task_golden():
    """Checks, by hand: category/overall averages unweighted over tasks; std of an average is
    the sample std of per-seed averages (dp3 A: 47.5, 52.5, 50 -> 2.5); 48.25 rounds half-up
    to 48.3; ties share the best mark (t3); a partial average (ours overall, t5 missing)
    cannot be best; fewer seeds are flagged with a dagger."""
    table = build_per_task_table(hand_made(), COLUMNS, CATS, digits=1)
    table.caption = "CAP"
    assert per_task_markdown(table) == GOLDEN_MD
    rows = list(csv.reader(io.StringIO(per_task_csv(table))))
    width = len(COLUMNS) + 2  # category, task, the means; then std/interval/interim per column
    assert "\n".join(",".join(r[:width]) for r in rows) + "\n" == GOLDEN_CSV
    assert rows[0][width : width + 4] == ["dp3 std", "dp3 ci_low", "dp3 ci_high", "dp3 interim"]
    assert rows[1][width : width + 4] == ["5", "", "", "false"]  # t1: 3 seeds, no interval


def test_single_category_has_no_category_rows_and_other_precision():
    table = build_per_task_table(hand_made(), COLUMNS, dict.fromkeys(CATS, "All"), digits=2)
    assert [r.task for r in table.rows] == [*CATS, "Overall Average"]
    ref = table.rows[-1].cells["ref (published)"]
    assert fmt_number(ref.mean, 2) == "40.60"


@pytest.mark.parametrize(
    ("value", "digits", "text"),
    [(48.25, 1, "48.3"), (0.4825 * 100, 1, "48.3"), (2.5, 0, "3"), (67.4285, 2, "67.43"),
     (-0.04, 1, "0.0"), (7.000000000000001, 0, "7")],
)  # fmt: skip
def test_half_up_rounding(value, digits, text):
    assert fmt_number(value, digits) == text


@pytest.fixture(scope="module")
def study(tmp_path_factory):
    """Two axes, two seeds, per-task runs; one run still RUNNING, one task never run."""
    root = tmp_path_factory.mktemp("report")
    uri = store_uri(root)
    w = StudyWriter(uri, root, "abl")
    parent = w.parent(rule="best_k_mean:2", variants=["dp3", "ours", "no_gate", "short"])
    base = {"dp3": 0.4, "ours": 0.7, "no_gate": 0.5, "short": 0.6}
    params = {"dp3": 1_000_000, "ours": 1_035_200, "no_gate": 1_020_000, "short": 1_035_200}
    axes = {"dp3": "guidance", "ours": "guidance", "no_gate": "guidance", "short": "offsets"}
    for variant, b in base.items():
        for t_i, task in enumerate(("reach", "push", "pick")):
            for seed in (0, 1):
                if variant == "short" and task == "pick":
                    continue  # never run
                status = (
                    "RUNNING" if (variant, task, seed) == ("no_gate", "push", 1) else "FINISHED"
                )
                curve = {e: min(1.0, b + 0.05 * t_i + 0.02 * seed + 0.01 * e) for e in (1, 2, 3)}
                w.run(
                    variant, axes[variant], task, seed, {task: curve}, 20, status, params[variant]
                )
    return uri, parent, root


def test_report_end_to_end(study, tmp_path):
    uri, parent, _ = study
    result = make_report("abl", uri, tmp_path / "out", ReportOptions(figure=True, reps=200))
    names = sorted(p.name for p in result.paths)
    assert names == sorted(
        [f"{s}.{f}" for s in ("per_task", "summary") for f in ("md", "csv", "tex")]
        + ["ablation.png", "ablation.pdf", "checkpoints.png"]
    )
    md = (tmp_path / "out" / "per_task.md").read_text()
    assert "checkpoint: mean of best 2 evaluations" in md
    assert "seeds: 2;" in md and "episodes per task and evaluation: 20" in md
    assert "short: missing 1 of 3 (pick); runs: no runs" in md
    # The RUNNING seed stands in with its latest evaluations, labelled interim, never missing.
    assert "no_gate × push" not in md
    assert "‡ Interim — no_gate seed 1: RUNNING run, latest evaluation at epoch 3" in md
    assert "includes interim results of 1 unfinished run(s)" in md
    assert "**" in md and "†" in md and "‡" in md
    rows = list(csv.reader(io.StringIO((tmp_path / "out" / "per_task.csv").read_text())))
    assert rows[0][:6] == ["category", "task", "dp3", "ours", "no_gate", "short"]
    assert rows[-1][:2] == ["Overall", "Overall Average"]
    assert rows[-1][5] == "66"  # short: partial average over reach and push
    summary = (tmp_path / "out" / "summary.md").read_text()
    assert "### guidance" in summary and "### offsets" in summary
    assert "+3.52%" in summary and "1.04M" in summary  # parameter overhead vs dp3
    assert "| better | 3 / 0 / 0 |" in summary  # ours: paired Δ resolved on every task
    assert "Holm-adjusted" in summary and "hierarchical posterior" in summary
    logged = {a.path for a in MlflowClient(uri).list_artifacts(parent, "report")}
    assert {f"report/{n}" for n in names} == logged


def test_figures_have_one_panel_per_axis(study, tmp_path):
    uri, _, _ = study
    rep = build_report(uri, "abl", ReportOptions(reps=100))
    fig = ablation_figure(rep.summary)
    assert [ax.get_title() for ax in fig.axes] == ["guidance", "offsets", "", ""]
    assert fig.axes[2].get_ylabel() == "Δ vs dp3 (pp)"
    assert all(p.stat().st_size > 1000 for p in save(fig, tmp_path / "abl"))
    sections = [(a, [r.info.label for r in rows]) for a, rows in rep.summary.sections()]
    curves = checkpoint_figure(rep.tidy, sections)
    assert len(curves.axes) == 2
    assert len(curves.axes[0].lines) == 3  # dp3, ours, no_gate


def test_fixed_epoch_rule_and_override(study, tmp_path):
    uri, _, _ = study
    rep = build_report(uri, "abl", ReportOptions(checkpoint="epoch:1", reps=100))
    assert rep.rule.describe() == "checkpoint: epoch 1"
    ng = rep.per_task.rows[1].cells["no_gate"]  # push: the RUNNING seed was evaluated at 1
    assert ng.seeds == 2 and not ng.partial


def cli_app() -> typer.Typer:
    app = typer.Typer()
    app.command("report")(report)
    app.command("import-results")(import_results)
    return app


def test_cli_unknown_study_lists_studies(study, tmp_path):
    _, _, root = study
    res = CliRunner().invoke(cli_app(), ["report", "nope", "--workdir", str(root)])
    assert res.exit_code == 2
    assert "unknown study 'nope'" in res.output and "abl" in res.output


def test_cli_report_from_spec_name(study, tmp_path):
    _, _, root = study
    spec = tmp_path / "abl.yaml"
    spec.write_text("name: abl\nunrelated: {keys: 1}\n")
    out = tmp_path / "r"
    args = ["report", str(spec), "--workdir", str(root), "--out", str(out), "--format", "csv"]
    res = CliRunner().invoke(cli_app(), args)
    assert res.exit_code == 0, res.output
    assert sorted(p.name for p in out.iterdir()) == ["per_task.csv", "summary.csv"]
    bad = CliRunner().invoke(cli_app(), [*args[:-1], "docx"])
    assert bad.exit_code == 2 and "unknown format" in bad.output


def test_study_with_only_unfinished_runs_still_renders(study, tmp_path):
    uri, _, root = study
    w = StudyWriter(uri, root, "early")
    w.parent()
    w.run("dp3", "main", "reach", 0, {"reach": {1: 0.5}}, status="RUNNING")
    w.run("ours", "main", "reach", 0, {}, status="FAILED")
    result = make_report("early", uri, tmp_path, ReportOptions(figure=True, reps=50))
    md = (tmp_path / "per_task.md").read_text()
    # The running dp3 run's evaluation is reported, as interim, with its episode interval.
    assert "| reach | **50.0** [22.4, 77.6]‡ | – |" in md  # Jeffreys for 5 of 10
    assert "| **Overall Average** | **50.0**‡ | – |" in md
    assert "‡ Interim — dp3 seed 0: RUNNING run, latest evaluation at epoch 1" in md
    assert "ours: missing 1 of 1 (all tasks); runs: 1 FAILED" in md
    assert len(result.missing) == 1 and (tmp_path / "ablation.pdf").exists()
    w2 = StudyWriter(uri, root, "empty")
    w2.parent()
    with pytest.raises(ReportError, match="no runs yet"):
        make_report("empty", uri, tmp_path, ReportOptions())
