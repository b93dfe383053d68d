"""conclusions.md: the paragraph a study's report writes about what it can conclude."""

from __future__ import annotations

import pytest

from ablate import vocab
from ablate.report.build import ReportOptions, make_report, make_report_from
from ablate.report.conclusions import _mechanism, gate_init_of
from ablate.report.mechanism import MechanismRow
from ablate.tracking.export import RECORDS_DIR
from tests.ablate._study_store import StudyWriter, store_uri

TASKS = ("reach", "push", "pick", "door")
SUCCESS = {"dp3": 0.8, "ours": 0.8, "worse": 0.15, "level": 0.8}
AXIS = {"dp3": "guidance", "ours": "guidance", "worse": "guidance", "level": "offsets"}


@pytest.fixture(scope="module")
def study(tmp_path_factory):
    """ours, dp3 level with it, 'worse' far below (resolved), 'level' level with it."""
    root = tmp_path_factory.mktemp("concl")
    uri = store_uri(root)
    w = StudyWriter(uri, root, "concl")
    w.parent(variants=list(SUCCESS))
    for variant, success in SUCCESS.items():
        for seed in (0, 1, 2):
            value = success + 0.05 * (seed - 1)
            evals = {t: {1: value} for t in TASKS}
            run_id = w.run(variant, AXIS[variant], vocab.MIXED, seed, evals, episodes=40)
            if variant != "dp3":
                mech = {"gate": 0.30 + 0.02 * seed, "trend_effect": 0.2 + 0.05 * seed}
                w.tracker.log_mechanism(run_id, mech, 1)
    out = root / "report"
    make_report("concl", uri, out, ReportOptions(formats=("md", "csv"), reps=400))
    return out


def test_the_paragraph_says_what_is_resolved_and_what_it_cannot_tell_apart(study) -> None:
    text = (study / "conclusions.md").read_text()
    assert text.startswith("**What this study concludes.** Study concl (")
    resolved, _, rest = text.partition("It cannot tell apart from ours")
    assert "Resolved against ours: worse -65.0 [" in resolved and "(worse)" in resolved
    assert "level" not in resolved and "dp3" not in resolved.split("Resolved")[1]
    assert "the baseline: dp3 +0.0 [" in rest and "offsets: level +0.0 [" in rest
    assert "rules out a harm larger than" in rest
    # the numbers are the summary's: its Δ vs ours for 'level', as the CSV has it
    summary = (study / "summary.md").read_text()
    level_row = next(line for line in summary.splitlines() if line.startswith("| level |"))
    assert level_row.split(" | ")[8].split(" [")[0] in rest  # the Δ vs ours column
    assert "The trend pathway of ours was active" in text
    assert "from 0.119 at initialisation" in text  # sigmoid(-2), from the run's config


def test_the_paragraph_is_recomputed_from_the_records(study, tmp_path) -> None:
    make_report_from(study / RECORDS_DIR, None, tmp_path, ReportOptions(formats=("md",), reps=400))
    assert (tmp_path / "conclusions.md").read_text() == (study / "conclusions.md").read_text()


@pytest.mark.fast
def test_a_gate_that_stayed_at_its_initial_openness_is_not_called_active() -> None:
    closed = MechanismRow("ours", "guidance", 3, 3, {
        vocab.METRIC_MECHANISM_PREFIX + "gate": [0.118, 0.120, 0.119],
        vocab.METRIC_MECHANISM_PREFIX + "trend_effect": [0.01, 0.02, 0.015],
    })  # fmt: skip
    init = gate_init_of({"policy": {"trend": {"gate_bias": -2.0}}})
    assert init == pytest.approx(0.1192, abs=1e-4)
    assert "was not shown to be active" in _mechanism("ours", [closed], init)
    assert _mechanism("ours", [], init) == "" and gate_init_of({}) is None
