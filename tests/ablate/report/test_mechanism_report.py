"""The report's mechanism table and panel: the probe's values at each run's chosen checkpoint,
averaged over seeds, read the same from the store and from run records."""

from __future__ import annotations

import pytest

from ablate import vocab
from ablate.report.build import ReportOptions, make_report, make_report_from
from ablate.report.mechanism import cell
from ablate.tracking.export import RECORDS_DIR
from tests.ablate._study_store import StudyWriter, store_uri

GATE = {("ours", 0): 0.20, ("ours", 1): 0.30, ("ours", 2): 0.40, ("no_gate", 0): None}


@pytest.fixture(scope="module")
def probed(tmp_path_factory):
    """dp3 (no gate), ours at 3 seeds with the probe, no_gate with one run never probed."""
    root = tmp_path_factory.mktemp("mech")
    uri = store_uri(root)
    w = StudyWriter(uri, root, "mech")
    w.parent(rule="last", variants=["dp3", "ours", "no_gate"])
    for variant, seeds in (("dp3", (0, 1, 2)), ("ours", (0, 1, 2)), ("no_gate", (0, 1))):
        for seed in seeds:
            curve = {e: 0.4 + 0.1 * e for e in (1, 2, 3)}
            run_id = w.run(variant, "guidance", vocab.MIXED, seed, {"reach": curve, "push": curve})
            if (variant, seed) == ("no_gate", 0):
                continue  # trained before the probe existed
            for epoch in (1, 2, 3):
                values = {"latency_ms": 10.0 + seed, "trend_effect": 0.01 * epoch}
                if variant == "ours":  # the gate opens over training; epoch 3 is chosen
                    values["gate"] = GATE[(variant, seed)] * epoch / 3
                if variant == "dp3":
                    values.pop("trend_effect")
                w.tracker.log_mechanism(run_id, values, epoch)
    return uri, root


def test_mechanism_table_reads_the_chosen_checkpoint_and_averages_over_seeds(
    probed, tmp_path
) -> None:
    uri, _ = probed
    result = make_report("mech", uri, tmp_path / "out", ReportOptions(figure=True, reps=100))
    names = {p.name for p in result.paths}
    assert {"mechanism.md", "mechanism.csv", "mechanism.png"} <= names
    md = (tmp_path / "out" / "mechanism.md").read_text()
    rows = {
        line.split(" | ")[0].strip("| "): line for line in md.splitlines() if line.startswith("| ")
    }
    assert cell([0.2, 0.3, 0.4], 3) in rows["ours"]  # the values at epoch 3, not the curve's
    assert cell([0.2, 0.3, 0.4], 3).startswith("0.300 [0.052, 0.548]")  # t(2) interval
    assert " | - | " in rows["dp3"]  # no gate: a dash, not a zero
    assert "| 2 (1 probed) |" in rows["no_gate"]
    assert "checkpoint rule: last" in md and "1 run(s) trained before the probe" in md
    csv = (tmp_path / "out" / "mechanism.csv").read_text()
    assert "ours,guidance,mech/gate,3,0.3,0.2;0.3;0.4" in csv


def test_mechanism_table_is_recomputed_from_the_records(probed, tmp_path) -> None:
    uri, _ = probed
    make_report("mech", uri, tmp_path / "a", ReportOptions(reps=100))
    make_report_from(tmp_path / "a" / RECORDS_DIR, "mech", tmp_path / "b", ReportOptions(reps=100))
    for name in ("mechanism.md", "mechanism.csv"):
        assert (tmp_path / "a" / name).read_text() == (tmp_path / "b" / name).read_text()


def test_a_rule_that_averages_evaluations_reads_the_latest(probed, tmp_path) -> None:
    uri, _ = probed
    options = ReportOptions(reps=100, checkpoint="best_k_mean:2")
    make_report("mech", uri, tmp_path / "out", options)
    md = (tmp_path / "out" / "mechanism.md").read_text()
    assert cell([0.2, 0.3, 0.4], 3) in md and "each run's latest evaluation" in md


@pytest.mark.fast
def test_a_cell_from_one_seed_has_no_interval_and_from_none_a_dash() -> None:
    assert cell([0.25], 2) == "0.25" and cell([], 2) == "-"
