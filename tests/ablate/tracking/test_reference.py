"""Published numbers: CSV validation, MLflow round trip, and the shipped RoboTwin example."""

from __future__ import annotations

import csv
import io
from pathlib import Path

import pandas as pd
import pytest
from typer.testing import CliRunner

from ablate.report.build import ReportOptions, build_report, make_report, make_report_from
from ablate.report.categories import ROBOTWIN_CATEGORIES, ROBOTWIN_GROUPS
from ablate.report.formatting import fmt_number
from ablate.report.tables import build_per_task_table
from ablate.tracking.reference import ReferenceImportError, import_reference, read_reference_csv
from ablate.tracking.results import load_study_runs
from tests.ablate._study_store import StudyWriter, store_uri
from tests.ablate.report.test_report import cli_app

ROBOTWIN_CSV = (
    Path(__file__).resolve().parents[3] / "specs" / "references" / "robotwin_guidance.csv"
)
WIDE = """\
category,task,DP3*,Ours*,RDT
Grasp,reach,95,100,81
Grasp,push,82,100,
Place,pick,20,30,23
"""


def write(tmp_path: Path, text: str, name: str = "ref.csv") -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("category,name,A\nx,t,1\n", "needs a 'task' column"),
        ("task\nt\n", "no system columns"),
        ("task,A,A\nt,1,2\n", "unique"),
        ("task,A\nt,abc\n", "ref.csv:2, column 'A': 'abc' is not a number"),
        ("task,A\nt,101\n", "not a success rate in percent"),
        ("task,A\nt,1\nt,2\n", "ref.csv:3: task 't' appears twice"),
        ("task,A\n", "no task rows"),
    ],
)
def test_csv_errors_name_file_row_and_column(tmp_path, text, message):
    with pytest.raises(ReferenceImportError, match=message):
        read_reference_csv(write(tmp_path, text))


def test_csv_without_category_and_with_percent_signs(tmp_path):
    table = read_reference_csv(write(tmp_path, "task,A\nt1,12.5%\nt2,\n"))
    assert table.values == {"A": {"t1": 12.5}} and table.categories == {"t1": "", "t2": ""}


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    root = tmp_path_factory.mktemp("reference")
    return store_uri(root), root


def test_import_round_trips_into_the_same_per_task_table(store, tmp_path):
    uri, root = store
    src = write(tmp_path, WIDE)
    import_reference(uri, "pub", src, artifact_location=(root / "art").as_uri())
    records = load_study_runs(uri, "pub")
    assert [r.variant for r in records] == ["DP3*", "Ours*", "RDT"]
    assert all(r.imported and r.status == "FINISHED" for r in records)
    out = tmp_path / "out"
    make_report("pub", uri, out, ReportOptions(formats=("csv", "md"), reps=100))
    got = list(csv.reader(io.StringIO((out / "per_task.csv").read_text())))
    assert got[0][:5] == [
        "category",
        "task",
        "DP3* (published)",
        "Ours* (published)",
        "RDT (published)",
    ]
    assert [r[:5] for r in got[1:]] == [
        ["Grasp", "reach", "95", "100", "81"],
        ["Grasp", "push", "82", "100", ""],
        ["Grasp", "Category Avg.", "88.5", "100", "81"],
        ["Place", "pick", "20", "30", "23"],
        ["Place", "Category Avg.", "20", "30", "23"],
        ["Overall", "Overall Average", "65.666666667", "76.666666667", "52"],
    ]
    md = (out / "per_task.md").read_text()
    assert "RDT (published): not reported for 1 task(s): push" in md
    assert "published numbers only" in md
    # The report's own CSV imports again (average rows skipped) and gives the same table.
    import_reference(uri, "pub2", out / "per_task.csv")
    again = tmp_path / "again"
    make_report("pub2", uri, again, ReportOptions(formats=("csv",), reps=100))
    assert (again / "per_task.csv").read_text() == (out / "per_task.csv").read_text()


def test_reimport_replaces_and_published_sits_beside_measured(store, tmp_path):
    uri, root = store
    w = StudyWriter(uri, root, "mixed_study")
    w.parent(baseline="DP3*", method="ours")
    w.run("ours", "guidance", "reach", 0, {"reach": {10: 0.99}})
    src = write(tmp_path, WIDE)
    import_reference(uri, "mixed_study", src, axis="guidance")
    import_reference(uri, "mixed_study", src, axis="guidance")
    assert len(load_study_runs(uri, "mixed_study", all_attempts=True)) == 4  # 1 + 3, not 1 + 6
    rep = build_report(uri, "mixed_study", ReportOptions(reps=100))
    assert list(rep.columns) == ["ours", "DP3* (published)", "Ours* (published)", "RDT (published)"]
    reach = rep.per_task.rows[0]
    assert reach.task == "reach" and reach.cells["ours"].mean == pytest.approx(99.0)
    # 100 vs 99 (one run of 10 episodes): nothing resolved, so nothing is bold
    assert not any(c.best for c in reach.cells.values())
    # The baseline named by the parent run resolves to the published column of that name.
    assert rep.summary.baseline == "DP3* (published)"


def test_cli_import_results(store, tmp_path):
    _, root = store
    res = CliRunner().invoke(
        cli_app(),
        ["import-results", str(write(tmp_path, WIDE)), "--study", "cli", "--workdir", str(root)],
    )
    assert res.exit_code == 0, res.output
    assert "imported 3 reference run(s)" in res.output
    bad = CliRunner().invoke(
        cli_app(),
        ["import-results", str(tmp_path / "none.csv"), "--study", "x", "--workdir", str(root)],
    )
    assert bad.exit_code == 2 and "no such file" in bad.output


def test_shipped_robotwin_table_reproduces_the_paper_averages():
    """The appendix's guidance ablation: Average row 56.1, 62.8, 57.1, 57.3, 58.6; its tasks
    and categories are the RoboTwin2.0 mapping."""
    table = read_reference_csv(ROBOTWIN_CSV)
    assert table.systems == ["DP3*", "Ours*", "w/o gate", "Diff. pred.", "w/o norm."]
    assert table.categories == ROBOTWIN_CATEGORIES and len(ROBOTWIN_GROUPS) == 7
    rows = [
        {"label": s, "task": t, "seed": 0, "success": v / 100}
        for s in table.systems
        for t, v in table.values[s].items()
    ]
    per_task = build_per_task_table(pd.DataFrame(rows), table.systems, table.categories, 1)
    overall = per_task.rows[-1].cells
    shown = [fmt_number(overall[s].mean, 1) for s in table.systems]
    assert shown == ["56.1", "62.8", "57.1", "57.3", "58.6"]
    # Paper's main table: Ours* Multi-Object Stacking 48.25 -> 48.3, Single-Arm 87.7.
    cat = {r.category: r.cells for r in per_task.rows if r.kind == "category"}
    assert fmt_number(cat["Multi-Object Stacking"]["Ours*"].mean, 1) == "48.3"
    assert fmt_number(cat["Single-Arm Object Handling"]["Ours*"].mean, 1) == "87.7"


# The paper's own averages of each shipped table (tab:robotwin_full's overall row, the Avg.
# column of tab:cross_benchmark_results and tab:real_robot_results, the Average row of the
# appendix's offset and injection slices, tab:act_trend's Mean, tab:libero_ablations' overall SR): the CSVs were parsed
# from its tables, and these recompute from them.
PAPER_AVERAGES = {
    "robotwin_systems.csv": {
        "RDT": 34.5, "pi0": 46.4, "ACT": 29.7, "DP": 28.0, "DP3*": 56.1, "Ours*": 62.8,
    },
    "dexart_systems.csv": {"DP": 42.5, "SimpleDP3": 47.5, "DP3": 52.0, "Ours": 59.25},
    "real_robot_systems.csv": {"DP": 33.0, "SimpleDP3": 43.0, "DP3": 49.0, "Ours": 72.0},
    "robotwin_offsets.csv": {
        "DP3*": 56.1, "Ours*": 62.8, "7 offsets": 56.6, "short range": 55.4, "long range": 57.4,
        "2 offsets": 55.8, "single near": 54.9, "single far": 55.2,
    },
    "robotwin_injection.csv": {"DP3*": 56.1, "Ours*": 62.8, "All-block": 55.8, "Cross-attn": 52.9},
    "robotwin_act_six.csv": {"ACT": 24.00, "ACT + Trend": 51.67},
    "libero40_guidance.csv": {
        "DP3": 37.08, "Ours": 71.93, "Parameter-Matched Latent": 44.87,
        "Explicit Future-Point Conditioning": 65.28,
    },
}  # fmt: skip


@pytest.mark.parametrize("name", sorted(PAPER_AVERAGES))
def test_the_shipped_tables_average_to_the_papers_numbers(name: str) -> None:
    table = read_reference_csv(ROBOTWIN_CSV.parent / name)
    for system, expected in PAPER_AVERAGES[name].items():
        values = table.values[system]
        assert len(values) == len(table.tasks)  # every task reported
        assert abs(sum(values.values()) / len(values) - expected) <= 0.05 + 1e-9, system


def test_another_benchmarks_numbers_stand_beside_the_study(store, tmp_path):
    """Published numbers of another benchmark (--benchmark) never enter the study's tables,
    tasks or Δs: they fill paper.md beside it, one column per benchmark, under the variant a
    column was mapped to (--as); DP on one benchmark and DP on another are two systems'
    numbers (a re-import of one replaces only its own); paper.md recomputes from records."""
    uri, root = store
    w = StudyWriter(uri, root, "systems_here")
    w.parent(baseline="dp3", method="ours")
    w.run("dp3", "system", "reach", 0, {"reach": {10: 0.5}})
    w.run("ours", "system", "reach", 0, {"reach": {10: 0.7}})
    w.run("short", "offsets", "reach", 0, {"reach": {10: 0.6}})
    w.run("wide", "injection", "reach", 0, {"reach": {10: 0.6}})  # no paper number
    first = write(
        tmp_path, "task,DP,DP3,Ours,Short\nfaucet,23,36,41,30\nlaptop,69,77,87,70\n", "a.csv"
    )
    second = write(tmp_path, "task,DP,DP3,Ours\npush,40,50,75\n", "b.csv")
    mapping = {"DP3": "dp3", "Ours": "ours", "Short": "short"}
    for path, bench in ((first, "DexArt"), (second, "real robot"), (second, "real robot")):
        stands_for = {k: v for k, v in mapping.items() if k in path.read_text()}
        import_reference(uri, "systems_here", path, benchmark=bench, stands_for=stands_for)
    assert len(load_study_runs(uri, "systems_here", all_attempts=True)) == 4 + 4 + 3
    with pytest.raises(ReferenceImportError, match="no column 'DP4' to map"):
        import_reference(uri, "systems_here", first, benchmark="DexArt", stands_for={"DP4": "x"})
    out = tmp_path / "out"
    make_report("systems_here", uri, out, ReportOptions(formats=("csv", "md"), reps=100))
    assert "faucet" not in (out / "per_task.md").read_text()  # not the study's tasks
    assert "published" not in (out / "summary.md").read_text()
    rows = {r[0]: r for r in csv.reader(io.StringIO((out / "paper.csv").read_text()))}
    head = rows["system"]
    dex, real = head.index("paper_DexArt_pct"), head.index("paper_real robot_pct")
    assert float(rows["dp3"][dex]) == 56.5 and float(rows["dp3"][real]) == 50.0
    assert float(rows["ours"][dex]) == 64.0 and float(rows["ours"][real]) == 75.0
    assert float(rows["DP"][dex]) == 46.0 and float(rows["DP"][real]) == 40.0
    assert rows["DP"][head.index("success_pct")] == ""  # a system only the paper has
    assert float(rows["dp3"][head.index("delta_method_pp")]) == pytest.approx(-20.0)
    md = (out / "paper.md").read_text()
    assert "| dp3 |" in md and "DexArt (paper, %)" in md and "too few to rank" in md
    assert "Δ vs ours of the paper's sign for 2 of 2" in md  # dp3 and short below ours, as there
    # per axis (the baseline and method belong to every axis): offsets has dp3, ours, short;
    # here dp3 < short < ours, in the paper short < dp3 < ours
    assert "**Agreement with the paper, per axis**" in md
    assert "| offsets | DexArt | 3 | 0.50 | 2 of 2 |" in md  # here 50<60<70, paper 50<56.5<64
    assert "| injection | DexArt | 2 | too few | 1 of 1 |" in md
    again = tmp_path / "again"
    make_report_from(
        out / "records", "systems_here", again, ReportOptions(formats=("md",), reps=100)
    )
    assert (again / "paper.md").read_text() == md


def test_cli_maps_columns_only_with_a_benchmark(store, tmp_path):
    _, root = store
    src = write(tmp_path, WIDE)
    args = ["import-results", str(src), "--study", "cli2", "--workdir", str(root)]
    res = CliRunner().invoke(cli_app(), [*args, "--as", "DP3*=dp3"])
    assert res.exit_code == 2 and "give --benchmark too" in res.output
    res = CliRunner().invoke(cli_app(), [*args, "--benchmark", "RoboTwin2.0", "--as", "DP3*"])
    assert res.exit_code == 2 and "expected COLUMN=VARIANT" in res.output
    res = CliRunner().invoke(cli_app(), [*args, "--benchmark", "RoboTwin2.0", "--as", "DP3*=dp3"])
    assert res.exit_code == 0, res.output
    twice = [*args, "--benchmark", "X", "--as", "DP3*=dp3", "--as", "Ours*=dp3"]
    res = CliRunner().invoke(cli_app(), twice)
    assert res.exit_code == 2 and "more than one column mapped to 'dp3'" in res.output
    res = CliRunner().invoke(cli_app(), [*args, "--benchmark", "a|b"])
    assert res.exit_code == 2 and "without '|'" in res.output
