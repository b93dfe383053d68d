"""A damaged latest checkpoint (truncated, a flipped bit, deleted) of an interrupted run: the
journal's sha256 finds it, the run resumes from the previous generation, says so, and ends
with the numbers of an uninterrupted run; with no sound generation it restarts from scratch."""

from __future__ import annotations

import logging
import shutil
from collections.abc import Callable
from pathlib import Path

import pytest

from ablate.execution import worker
from ablate.execution.journal import CHECKPOINT, PREVIOUS, Journal
from ablate.execution.worker import run_one
from ablate.plan.runs import plan
from ablate.spec.loading import load_spec
from tests.ablate import faults
from tests.ablate.conftest import tiny_study

pytestmark = [pytest.mark.sim, pytest.mark.subprocess]


def _truncate(path: Path) -> None:
    path.write_bytes(path.read_bytes()[: path.stat().st_size // 2])


def _flip_a_bit(path: Path) -> None:
    data = bytearray(path.read_bytes())
    data[len(data) // 2] ^= 0x10
    path.write_bytes(bytes(data))


DAMAGE: dict[str, Callable[[Path], None]] = {
    "truncated": _truncate,
    "bit-flipped": _flip_a_bit,
    "deleted": Path.unlink,
}
SCRATCH = "no sound generation"  # the latest deleted and the previous truncated


def test_a_damaged_latest_checkpoint_falls_back_a_generation(
    write_yaml, workdir, tmp_path, monkeypatch, caplog
) -> None:
    spec = load_spec(
        write_yaml("s.yaml", tiny_study(seeds=[0])), ["train.epochs=4", "eval.every_epochs=1"]
    )
    run = next(r for r in plan(spec) if r.variant == "ours")
    interrupted = tmp_path / "interrupted"
    monkeypatch.setattr(worker, "EPOCH_HOOKS", [faults.hook(faults.Fault(epoch=4))])
    with pytest.raises(RuntimeError, match="fault injected at epoch 4"):
        run_one(run, run_dir=interrupted, cache_dir=workdir.data_dir)
    monkeypatch.setattr(worker, "EPOCH_HOOKS", [])
    assert (interrupted / CHECKPOINT).is_file() and (interrupted / PREVIOUS).is_file()
    # The hook runs after the epoch's checkpoint: epoch 4's is the latest, epoch 3's the previous.
    assert [r["step"] for r in Journal(interrupted / "events.jsonl").checkpoints()] == [1, 2, 3, 4]

    cases = {**DAMAGE, SCRATCH: None}
    results, notes = {}, {}
    for name, damage in cases.items():
        run_dir = tmp_path / name.replace(" ", "-")
        shutil.copytree(interrupted, run_dir)
        if damage is None:
            (run_dir / CHECKPOINT).unlink()
            _truncate(run_dir / PREVIOUS)
        else:
            damage(run_dir / CHECKPOINT)
        events: list[dict] = []
        caplog.clear()
        with caplog.at_level(logging.WARNING, logger="ablate.execution.worker"):
            results[name] = run_one(
                run, run_dir=run_dir, cache_dir=workdir.data_dir, emit=events.append
            )
        notes[name] = [e["note"] for e in events if e["type"] == "recovered"]
        assert len(notes[name]) == 1 and notes[name][0] in caplog.text, name

    for name in DAMAGE:
        assert results[name].resumed_from_epoch == 3, name
        assert "resumed from the previous generation (epoch 3)" in notes[name][0]
    assert "missing" in notes["deleted"][0] and "sha256" in notes["truncated"][0]
    scratch = results[SCRATCH]
    assert scratch.resumed_from_epoch == 0 and "restarted from scratch" in notes[SCRATCH][0]
    # Every recovered run ends exactly where the one trained from scratch ends.
    for name, result in results.items():
        assert result.epochs == 4 and result.metrics["loss"] == scratch.metrics["loss"], name


def test_the_driver_tags_a_recovered_run(write_yaml, workdir) -> None:
    """The worker's 'recovered' event becomes the run's MLflow tag (real MLflow on sqlite)."""
    from mlflow.tracking import MlflowClient

    from ablate import vocab
    from ablate.execution.progress import StudyProgress
    from ablate.execution.run_recorder import RunItem, RunRecorder
    from ablate.tracking.tracker import Tracker

    spec = load_spec(write_yaml("s.yaml", tiny_study(seeds=[0])))
    run = plan(spec)[0]
    tracker = Tracker(workdir)
    tracker.experiment_id(spec.name, create=True)
    exp_id, parent_id = tracker.begin_study(spec)
    progress = StudyProgress(1, enabled=False)
    recorder = RunRecorder(workdir, tracker, exp_id, parent_id, {}, progress)
    item = RunItem([run])
    recorder.handle(item, {"type": "started", "run_key": run.run_key, "environment": {}})
    note = "the latest checkpoint (epoch 3) is missing; resumed from the previous generation"
    recorder.handle(item, {"type": "recovered", "run_key": run.run_key, "note": note})
    tags = MlflowClient(workdir.tracking_uri).get_run(item.mlflow_run_id).data.tags
    assert tags[vocab.TAG_CHECKPOINT_RECOVERY] == note
