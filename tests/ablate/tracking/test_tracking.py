"""Tracker against a real sqlite MLflow store: idempotent logging, stale runs, copies, statuses."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from ablate import vocab
from ablate.plan.runs import plan
from ablate.spec.loading import load_spec
from ablate.tracking.reader import flatten
from ablate.tracking.results import read_episode_rows
from ablate.tracking.run_log import episodes_artifact
from ablate.tracking.tracker import Tracker
from ablate.workdir import Workdir
from tests.ablate.tracking.conftest import SPEC


def _history(tracker: Tracker, run_id: str, key: str) -> list[tuple[int, float]]:
    return [(m.step, m.value) for m in tracker.client.get_metric_history(run_id, key)]


def test_study_parent_and_child_tags(tracked_study) -> None:
    spec, runs, tracker, exp_id, parent_id = tracked_study
    assert tracker.begin_study(spec) == (exp_id, parent_id)  # reused, not duplicated
    parent = tracker.client.get_run(parent_id).data.tags
    assert parent[vocab.TAG_KIND] == vocab.KIND_STUDY and parent[vocab.TAG_BASELINE] == "dp3"
    assert parent[vocab.TAG_METHOD] == "ours" and parent[vocab.TAG_CHECKPOINT_RULE] == "last"
    assert parent[vocab.TAG_BENCHMARK] == "fake" and json.loads(parent[vocab.TAG_VARIANTS]) == [
        "dp3",
        "ours",
    ]
    run_id = tracker.start_run(exp_id, parent_id, runs[1], None, attempt=1)
    child = tracker.client.get_run(run_id)
    tags = child.data.tags
    assert tags["mlflow.parentRunId"] == parent_id
    assert (tags[vocab.TAG_STUDY], tags[vocab.TAG_VARIANT], tags[vocab.TAG_TASK]) == (
        "study-a",
        "ours",
        "reach-v3",
    )
    assert tags[vocab.TAG_RUN_KEY] == runs[1].run_key and tags[vocab.TAG_SEED] == "0"
    assert int(tags[vocab.TAG_PARAMS]) == runs[1].params and tags[vocab.TAG_KIND] == vocab.KIND_RUN
    assert child.data.params["policy.trend.enabled"] == "True"
    assert child.data.params["policy.unet.down_dims"] == "[16, 32]"
    assert flatten({"a": {"b": [1, 2]}, "c": 3}) == {"a.b": "[1, 2]", "c": "3"}


def test_metrics_are_logged_once_per_step_also_after_reopening(tracked_study) -> None:
    _, runs, tracker, exp_id, parent_id = tracked_study
    run_id = tracker.start_run(exp_id, parent_id, runs[0], None, attempt=1)
    tracker.log_metrics(run_id, {"loss": 1.0}, 1)
    tracker.log_metrics(run_id, {"loss": 9.0}, 1)  # a replay: ignored
    rows = [{"epoch": 1, "task": "reach-v3", "eval_seed": 7, "seed": 7 + i, "success": i == 0,
             "steps": 5, "first_success_step": 3 if i == 0 else None} for i in range(2)]  # fmt: skip
    tracker.log_eval(run_id, 1, {"reach-v3": 0.5}, {"reach-v3": 2}, rows)
    tracker.fail_run(run_id, "boom", status="KILLED")
    # A new driver re-opens the interrupted run and replays the journal.
    again = Tracker(tracker.workdir)
    existing = again.study_runs(exp_id)[("dp3", "reach-v3", 0, runs[0].run_key)]
    assert again.start_run(exp_id, parent_id, runs[0], existing, attempt=2) == run_id
    again.log_metrics(run_id, {"loss": 5.0}, 1)
    again.log_metrics(run_id, {"loss": 0.5}, 2)
    again.log_eval(run_id, 1, {"reach-v3": 1.0}, {"reach-v3": 2}, rows)
    assert _history(again, run_id, "loss") == [(1, 1.0), (2, 0.5)]
    assert _history(again, run_id, vocab.METRIC_TASK_SUCCESS.format(task="reach-v3")) == [(1, 0.5)]
    assert _history(again, run_id, vocab.METRIC_TASK_EPISODES.format(task="reach-v3")) == [(1, 2.0)]
    assert _history(again, run_id, vocab.METRIC_SUCCESS) == [(1, 0.5)]
    table = json.loads(
        Path(again.client.download_artifacts(run_id, episodes_artifact(1))).read_text()
    )
    assert table["columns"] == list(vocab.EPISODE_COLUMNS) and len(table["data"]) == 2
    assert again.client.get_run(run_id).info.status == "RUNNING"


def test_stale_running_runs_become_killed(tracked_study) -> None:
    _, runs, tracker, exp_id, parent_id = tracked_study
    run_id = tracker.start_run(exp_id, parent_id, runs[0], None, attempt=1)
    assert set(tracker.mark_stale(exp_id)) == {"study-a", runs[0].name}
    run = tracker.client.get_run(run_id)
    assert run.info.status == "KILLED" and "driver stopped" in run.data.tags[vocab.TAG_ERROR]


def test_copy_into_another_study_and_statuses(tracked_study, fake_benchmark, write_yaml) -> None:
    spec, runs, tracker, exp_id, parent_id = tracked_study
    assert tracker.statuses(spec.name, runs, live=False) == ["pending", "pending"]
    run_id = tracker.start_run(exp_id, parent_id, runs[1], None, attempt=1)
    for epoch in (1, 2):
        tracker.log_metrics(run_id, {"loss": 1.0 / epoch}, epoch)
        tracker.log_eval(run_id, epoch, {"reach-v3": epoch / 2}, {"reach-v3": 2})
    assert tracker.statuses(spec.name, runs, live=True) == ["pending", "running"]
    assert tracker.statuses(spec.name, runs, live=False) == ["pending", "killed"]
    tracker.finish_run(run_id, None, 0)
    assert tracker.statuses(spec.name, runs, live=False) == ["pending", "finished"]

    other = load_spec(write_yaml("b.yaml", {**SPEC, "name": "study-b", "description": "x"}))
    b_runs = plan(other)
    assert b_runs[1].run_key == runs[1].run_key
    assert tracker.statuses(other.name, b_runs, live=False) == ["pending", "cached"]
    b_exp, b_parent = tracker.begin_study(other)
    source = tracker.finished_by_key()[runs[1].run_key]
    copy_id = tracker.copy_run(b_exp, b_parent, b_runs[1], source, None)
    copy = tracker.client.get_run(copy_id)
    assert copy.info.status == "FINISHED"
    assert copy.data.tags[vocab.TAG_SOURCE_RUN] == run_id
    assert copy.data.tags[vocab.TAG_SOURCE_STUDY] == "study-a"
    assert copy.data.tags[vocab.TAG_STUDY] == "study-b"
    key = vocab.METRIC_TASK_SUCCESS.format(task="reach-v3")
    assert _history(tracker, copy_id, key) == _history(tracker, run_id, key) == [(1, 0.5), (2, 1.0)]
    # Copies are never preferred as a source: the original is named.
    assert tracker.finished_by_key()[runs[1].run_key].info.run_id == run_id
    from ablate.tracking.watch import study_summaries

    summary = {row["study"]: row for row in study_summaries(tracker.workdir)}
    assert summary["study-a"] == {"study": "study-a", "runs": 1, "finished": 1, "running": 0,
                                  "failed": 0, "killed": 0}  # fmt: skip
    assert summary["study-b"]["finished"] == 1


def test_readers_see_what_the_writer_wrote(tracked_study) -> None:
    """The results reader (another module) parses our runs: the vocab.py contract holds."""
    from ablate.tracking.results import load_study_info, load_study_runs

    spec, runs, tracker, exp_id, parent_id = tracked_study
    run_id = tracker.start_run(exp_id, parent_id, runs[1], None, attempt=1)
    tracker.log_eval(run_id, 2, {"reach-v3": 0.5}, {"reach-v3": 2})
    tracker.finish_run(run_id, None, 0)
    tracker.end_study(parent_id, "FINISHED")
    info = load_study_info(tracker.workdir.tracking_uri, spec.name)
    assert (info.baseline, info.method, info.checkpoint_rule) == ("dp3", "ours", "last")
    (record,) = load_study_runs(tracker.workdir.tracking_uri, spec.name)
    assert (record.variant, record.task, record.seed, record.status) == (
        "ours",
        "reach-v3",
        0,
        "FINISHED",
    )
    assert record.params == runs[1].params
    assert [(p.epoch, p.task, p.success, p.episodes) for p in record.evals] == [
        (2, "reach-v3", 0.5, 2)
    ]


def _episodes(tracker: Tracker, run_id: str, tmp: Path) -> list[list]:
    rows = read_episode_rows(tracker.client, run_id, tmp)
    return [[row[c] for c in vocab.EPISODE_COLUMNS] for row in rows]


def _row(epoch: int, seed: int) -> dict:
    return {"epoch": epoch, "task": "reach-v3", "eval_seed": 100_000, "seed": seed,
            "success": True, "steps": 5, "first_success_step": 3}  # fmt: skip


def test_a_reopened_run_keeps_its_episodes_and_failures_surface(
    tracked_study, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from ablate.tracking.run_log import TrackingError

    _spec, runs, _tracker, exp_id, parent_id = tracked_study
    wd = Workdir.resolve(tmp_path / "wd")
    fresh = Tracker(wd).start_run(exp_id, parent_id, runs[0], None, attempt=1)
    again = Tracker(wd)  # a reopened run with no evaluation yet: "not there yet" is no error
    again.start_run(exp_id, parent_id, runs[0], again.client.get_run(fresh), attempt=2)

    first = Tracker(wd)
    run_id = first.start_run(exp_id, parent_id, runs[1], None, attempt=1)
    first.log_eval(
        run_id, 1, {"reach-v3": 1.0}, {"reach-v3": 2}, [_row(1, 100_000), _row(1, 100_001)]
    )
    # A later driver re-opens the interrupted run: its table is extended, never replaced.
    second = Tracker(wd)
    second.start_run(exp_id, parent_id, runs[1], second.client.get_run(run_id), attempt=2)
    second.log_eval(run_id, 2, {"reach-v3": 1.0}, {"reach-v3": 1}, [_row(2, 100_000)])
    assert [r[0] for r in _episodes(second, run_id, tmp_path / "a")] == [1, 1, 2]

    # The table exists but cannot be downloaded: reopening fails loudly, the record stays whole.
    from mlflow.store.artifact.local_artifact_repo import LocalArtifactRepository

    broken = Tracker(wd)

    def fail(*args, **kwargs):
        raise OSError("artifact store unreachable")

    with monkeypatch.context() as m:
        m.setattr(LocalArtifactRepository, "download_artifacts", fail)
        with pytest.raises(TrackingError, match=r"cannot be read.*artifact store unreachable"):
            broken.start_run(exp_id, parent_id, runs[1], broken.client.get_run(run_id), attempt=3)
    assert len(_episodes(Tracker(wd), run_id, tmp_path / "b")) == 3
