"""Episode tables per evaluation (issue 23, item 5): ``episodes/<epoch>.json``, each written
once by its evaluation, instead of the whole history rewritten at every evaluation; runs logged
before keep their single ``episodes.json``, which every reader still reads (alone or beside
newer per-evaluation tables of a resumed run)."""

from __future__ import annotations

import json

import pytest

from ablate import vocab
from ablate.plan.runs import plan
from ablate.spec.loading import load_spec
from ablate.tracking.results import RunArtifacts, load_episode_outcomes, load_study_runs
from ablate.tracking.run_log import episodes_artifact
from ablate.tracking.tracker import Tracker
from tests.ablate.tracking.conftest import SPEC

# Starts no heavy component, but each test creates a sqlite MLflow store (seconds): not fast.
pytestmark: list[pytest.MarkDecorator] = []


def _rows(epoch: int, n: int = 2, task: str = "reach-v3", start: int = 0) -> list[dict]:
    return [{"epoch": epoch, "task": task, "eval_seed": 100_000, "seed": 100_000 + i,
             "success": i % 2 == 0, "steps": 5, "first_success_step": 3 if i % 2 == 0 else None}
            for i in range(start, start + n)]  # fmt: skip


def _written(tracker: Tracker, monkeypatch) -> list[str]:
    """The artifact paths the tracker logs text to from now on."""
    paths: list[str] = []
    real = tracker.client.log_text

    def spy(run_id: str, text: str, artifact_file: str) -> None:
        paths.append(artifact_file)
        real(run_id, text, artifact_file)

    monkeypatch.setattr(tracker.client, "log_text", spy)
    return paths


def _outcomes(tracker: Tracker, spec, run_id: str) -> dict[int, dict]:
    records = [r for r in load_study_runs(tracker.workdir.tracking_uri, spec.name)
               if r.mlflow_run_id == run_id]  # fmt: skip
    out = load_episode_outcomes(tracker.workdir.tracking_uri, records)
    return {epoch: v for (_, _, epoch), v in sorted(out.items(), key=lambda kv: kv[0][2])}


def test_each_evaluation_writes_its_own_table_only(tracked_study, monkeypatch) -> None:
    spec, runs, tracker, exp_id, parent_id = tracked_study
    run_id = tracker.start_run(exp_id, parent_id, runs[0], None, attempt=1)
    written = _written(tracker, monkeypatch)
    for epoch in (1, 2, 3):
        tracker.log_eval(run_id, epoch, {"reach-v3": 0.5}, {"reach-v3": 2}, _rows(epoch))
    assert written == [episodes_artifact(e) for e in (1, 2, 3)] == [
        "episodes/1.json", "episodes/2.json", "episodes/3.json"
    ]  # fmt: skip
    tracker.log_eval(run_id, 2, {"reach-v3": 0.5}, {"reach-v3": 2}, _rows(2))  # a replay
    assert len(written) == 3  # nothing new: nothing written
    tracker.log_eval(run_id, 2, {"reach-v3": 0.5}, {"reach-v3": 3}, _rows(2, 1, start=2))
    assert written[3:] == ["episodes/2.json"]  # the extended evaluation alone, rewritten whole
    assert RunArtifacts(tracker.client, run_id).episode_tables() == [
        episodes_artifact(e) for e in (1, 2, 3)
    ]
    assert vocab.ARTIFACT_EPISODES not in {a.path for a in tracker.client.list_artifacts(run_id)}
    tracker.finish_run(run_id, None, 0)
    outcomes = _outcomes(tracker, spec, run_id)
    assert {e: len(v) for e, v in outcomes.items()} == {1: 2, 2: 3, 3: 2}
    assert outcomes[2] == {(100_000, 100_000): True, (100_000, 100_001): False,
                           (100_000, 100_002): True}  # fmt: skip


def test_a_run_with_the_old_single_table_is_read_resumed_and_copied(
    tracked_study, write_yaml
) -> None:
    spec, runs, tracker, exp_id, parent_id = tracked_study
    run_id = tracker.start_run(exp_id, parent_id, runs[1], None, attempt=1)
    for epoch in (1, 2):
        tracker.log_metrics(run_id, {vocab.METRIC_TASK_SUCCESS.format(task="reach-v3"): 0.5}, epoch)
    legacy = {"columns": list(vocab.EPISODE_COLUMNS),
              "data": [[r[c] for c in vocab.EPISODE_COLUMNS] for e in (1, 2) for r in _rows(e)]}  # fmt: skip
    tracker.client.log_text(run_id, json.dumps(legacy), vocab.ARTIFACT_EPISODES)  # as runs were
    tracker.fail_run(run_id, "interrupted", status="KILLED")
    assert {e: len(v) for e, v in _outcomes(tracker, spec, run_id).items()} == {1: 2, 2: 2}

    # A later driver resumes it: the replayed epoch 2 adds nothing, epoch 3 gets its own table.
    again = Tracker(tracker.workdir)
    again.start_run(exp_id, parent_id, runs[1], again.client.get_run(run_id), attempt=2)
    again.log_eval(run_id, 2, {"reach-v3": 0.5}, {"reach-v3": 2}, _rows(2))
    again.log_eval(run_id, 3, {"reach-v3": 1.0}, {"reach-v3": 2}, _rows(3))
    again.finish_run(run_id, None, 0)
    assert RunArtifacts(again.client, run_id).episode_tables() == [
        vocab.ARTIFACT_EPISODES,
        episodes_artifact(3),
    ]
    assert {e: len(v) for e, v in _outcomes(again, spec, run_id).items()} == {1: 2, 2: 2, 3: 2}

    # Copied into another study: both layouts travel, the copy reads the same episodes.
    other = load_spec(write_yaml("b.yaml", {**SPEC, "name": "study-b"}))
    b_exp, b_parent = again.begin_study(other)
    source = again.finished_by_key()[runs[1].run_key]
    copy_id = again.copy_run(b_exp, b_parent, plan(other)[1], source, None)
    assert RunArtifacts(again.client, copy_id).episode_tables() == [
        vocab.ARTIFACT_EPISODES,
        episodes_artifact(3),
    ]
    assert _outcomes(again, other, copy_id) == _outcomes(again, spec, run_id)
