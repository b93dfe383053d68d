"""An ablation's question: Δ vs the full method, with verdicts adjusted across each axis."""

from __future__ import annotations

from dataclasses import replace

import pytest

from ablate.report.build import ReportOptions, build_report
from ablate.report.figures import ablation_figure
from ablate.report.stats import Interval
from ablate.report.summary import _adjust_families
from ablate.report.summary_tables import summary_markdown
from ablate.report.uncertainty import DeltaResult
from tests.ablate._study_store import StudyWriter, store_uri

TASKS = ("reach", "push", "pick", "place")


@pytest.fixture(scope="module")
def ablation_store(tmp_path_factory):
    """dp3 0.3, ours 0.7 and three ablations of ours: one that hurts (0.35), two that don't."""
    root = tmp_path_factory.mktemp("wd")
    uri = store_uri(root)
    w = StudyWriter(uri, root, "abl")
    levels = {"dp3": 0.3, "ours": 0.7, "no_gate": 0.35, "short": 0.7, "long": 0.65}
    axes = {"dp3": "guidance", "ours": "guidance", "no_gate": "guidance", "short": "offsets",
            "long": "offsets"}  # fmt: skip
    w.parent(variants=list(levels))
    for variant, level in levels.items():
        for i, task in enumerate(TASKS):
            for seed in (0, 1, 2):
                rate = min(1.0, level + 0.05 * ((i + seed) % 3 - 1))
                w.run(variant, axes[variant], task, seed, {task: {10: rate}}, episodes=40)
    return uri


def test_every_variant_is_compared_with_the_baseline_and_the_method(ablation_store):
    rep = build_report(ablation_store, "abl", ReportOptions(reps=400))
    rows = {(r.axis, r.info.label): r for r in rep.summary.rows}
    method, hurt, same = (
        rows[("guidance", "ours")],
        rows[("guidance", "no_gate")],
        rows[("offsets", "short")],
    )
    assert method.delta_method is None and method.delta.verdict == "better"
    assert hurt.delta_method.verdict == "worse" and hurt.delta_method.interval.point < -0.25
    assert same.delta_method.verdict == "not resolved"
    assert rows[("guidance", "dp3")].delta_method.verdict == "worse"  # the baseline vs ours
    md = summary_markdown(rep.summary)
    assert "Δ vs ours (pp) [95% CI]" in md and "Verdict vs ours" in md
    assert "Holm adjustment across its family" in md and "study's method" in md
    fig = ablation_figure(rep.summary)
    assert fig.axes[len(rep.summary.sections())].get_ylabel() == "Δ vs ours (pp)"


def _delta(p: float, verdict: str = "better") -> DeltaResult:
    return DeltaResult(Interval(0.1, 0.01, 0.2, "test"), verdict, p_value=p)


def test_verdicts_are_holm_adjusted_within_each_axis(ablation_store):
    rep = build_report(ablation_store, "abl", ReportOptions(reps=200))
    rows = [r for r in rep.summary.rows if r.axis == "offsets" and r.role == "variant"]
    assert len(rows) == 2
    # Two ablations that each resolve alone (p 0.03, 0.04) fail as a family of two...
    family = [
        replace(rows[0], delta_method=_delta(0.03)),
        replace(rows[1], delta_method=_delta(0.04)),
    ]
    assert [r.delta_method.verdict for r in _adjust_families(family)] == ["not resolved"] * 2
    # ...while a strong one keeps its verdict, and another axis is another family.
    strong = [
        replace(rows[0], delta_method=_delta(0.001)),
        replace(rows[1], delta_method=_delta(0.04)),
    ]
    assert [r.delta_method.verdict for r in _adjust_families(strong)] == ["better", "better"]
    alone = [replace(rows[0], delta_method=_delta(0.03)),
             replace(rows[1], axis="other", delta_method=_delta(0.04))]  # fmt: skip
    assert [r.delta_method.verdict for r in _adjust_families(alone)] == ["better", "better"]


def test_a_pair_without_episode_records_is_named_unpaired(tmp_path):
    root = tmp_path / "wd"
    root.mkdir()
    uri = store_uri(root)
    w = StudyWriter(uri, root, "up")
    w.parent()
    for seed in (0, 1):
        w.run("dp3", "guidance", "reach", seed, {"reach": {10: 0.4}}, episodes=20)
        w.run("ours", "guidance", "reach", seed, {"reach": {10: 0.6}}, episodes=20,
              episode_records=False)  # fmt: skip
    rep = build_report(uri, "up", ReportOptions(reps=200))
    ours = next(r for r in rep.summary.rows if r.info.label == "ours")
    assert not ours.delta.paired
    md = summary_markdown(rep.summary)
    assert "(unpaired)" in md and "Unpaired (no per-episode records" in md and ": ours." in md
