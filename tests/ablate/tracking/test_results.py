"""results.py against a real sqlite MLflow store populated with the vocab.py conventions."""

from __future__ import annotations

import pytest

from ablate import vocab
from ablate.report.checkpoints import CheckpointRule, CheckpointRuleError, select_checkpoints
from ablate.tracking.results import (
    TIDY_COLUMNS,
    UnknownStudyError,
    list_studies,
    load_study_info,
    load_study_runs,
    study_tasks,
    tidy_table,
)
from tests.ablate._study_store import StudyWriter, store_uri


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    root = tmp_path_factory.mktemp("results")
    uri = store_uri(root)
    per_task = StudyWriter(uri, root, "pt")
    per_task.parent(benchmark="no-such-benchmark", rule="best_k_mean:2", variants=["dp3", "ours"])
    for variant, base in (("dp3", 0.4), ("ours", 0.6)):
        for task in ("reach", "push"):
            for seed in (0, 1):
                curve = {10: base - 0.2, 20: base + 0.1, 30: base}
                per_task.run(variant, "guidance", task, seed, {task: curve}, params=1000)
    # A failed attempt followed by a successful retry of the same identity.
    per_task.run("dp3", "guidance", "pick", 0, {"pick": {10: 0.9}}, status="FAILED")
    per_task.run("dp3", "guidance", "pick", 0, {"pick": {10: 0.1, 20: 0.2}})
    per_task.run("ours", "guidance", "pick", 0, {"pick": {10: 0.5}}, status="RUNNING")

    mixed = StudyWriter(uri, root, "mx")
    mixed.parent(baseline="dp3", method="ours")
    evals = {"reach": {5: 0.5, 10: 0.75}, "push": {5: 0.25, 10: 0.5}}
    mixed.run("dp3", "main", vocab.MIXED, 0, evals, episodes=20, params=5_860_000)
    return uri


def test_list_and_unknown_study(store):
    assert list_studies(store) == ["mx", "pt"]
    with pytest.raises(UnknownStudyError) as err:
        load_study_info(store, "nope")
    assert err.value.found == ["mx", "pt"]
    assert "mx, pt" in str(err.value)


def test_study_info_from_parent_tags(store):
    info = load_study_info(store, "pt")
    assert (info.baseline, info.method) == ("dp3", "ours")
    assert info.benchmark == "no-such-benchmark"
    assert info.checkpoint_rule == "best_k_mean:2"
    assert info.variant_order == ["dp3", "ours"]
    assert info.parent_run_id


def test_per_task_runs_and_retry_dedupe(store):
    records = load_study_runs(store, "pt")
    assert len(records) == 10  # 8 + the retried pick run + the running one
    pick = [r for r in records if r.task == "pick" and r.variant == "dp3"]
    assert len(pick) == 1 and pick[0].status == "FINISHED"
    assert [e.epoch for e in pick[0].evals] == [10, 20]
    assert len(load_study_runs(store, "pt", all_attempts=True)) == 11
    one = next(r for r in records if r.variant == "ours" and r.task == "push" and r.seed == 1)
    assert one.params == 1000 and one.axis == "guidance" and not one.imported
    assert [(e.epoch, e.episodes) for e in one.evals] == [(10, 10), (20, 10), (30, 10)]
    assert [e.success for e in one.evals] == pytest.approx([0.4, 0.7, 0.6])
    assert study_tasks(records) == ["reach", "push", "pick"]


def test_mixed_run_carries_task_names(store):
    (rec,) = load_study_runs(store, "mx")
    assert rec.task == vocab.MIXED and rec.params == 5_860_000
    assert sorted((e.task, e.epoch, e.success, e.episodes) for e in rec.evals) == [
        ("push", 5, 0.25, 20),
        ("push", 10, 0.5, 20),
        ("reach", 5, 0.5, 20),
        ("reach", 10, 0.75, 20),
    ]
    tidy = tidy_table([rec], {"reach": "A", "push": "B"})
    assert list(tidy.columns) == TIDY_COLUMNS
    assert set(tidy["category"]) == {"A", "B"}
    assert len(tidy) == 4


def test_checkpoint_rules_on_tracked_runs(store):
    tidy = tidy_table(load_study_runs(store, "pt"))
    best2 = select_checkpoints(tidy, "best_k_mean:2")
    row = best2[(best2.variant == "ours") & (best2.task == "push") & (best2.seed == 1)].iloc[0]
    assert row.success == pytest.approx((0.7 + 0.6) / 2)  # top 2 of 0.4, 0.7, 0.6
    assert row.n_evals == 3
    # 'last' needs finished runs: the running 'ours' pick run stands in, labelled interim ...
    last = select_checkpoints(tidy, "last")
    running = last[(last.variant == "ours") & (last.task == "pick")]
    assert running.interim.tolist() == [True]
    assert not last[last.status == "FINISHED"].interim.any()
    assert last[(last.variant == "dp3") & (last.task == "pick")].success.item() == 0.2
    # ... but its epoch-10 evaluation is final once made.
    e10 = select_checkpoints(tidy, "epoch:10")
    assert e10[(e10.variant == "ours") & (e10.task == "pick")].success.item() == 0.5
    assert not e10.interim.any()
    assert select_checkpoints(tidy, "epoch:25").empty


@pytest.mark.parametrize(
    ("text", "canonical", "phrase"),
    [
        ("last", "last", "checkpoint: last evaluation"),
        (" epoch : 1000 ", "epoch:1000", "checkpoint: epoch 1000"),
        ("best_k_mean:5", "best_k_mean:5", "checkpoint: mean of best 5 evaluations"),
        (None, "last", "checkpoint: last evaluation"),
    ],
)
def test_rule_parse(text, canonical, phrase):
    rule = CheckpointRule.parse(text)
    assert str(rule) == canonical and rule.describe() == phrase


@pytest.mark.parametrize("text", ["best", "epoch", "best_k_mean:0", "last:3", "epoch:-1"])
def test_rule_parse_errors(text):
    with pytest.raises(CheckpointRuleError):
        CheckpointRule.parse(text)
