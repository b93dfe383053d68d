"""run_one without Ray: event stream, evaluation records, journal replay on resume, faults."""

from __future__ import annotations

import pytest

from ablate.execution import worker
from ablate.execution.worker import Journal, run_one
from ablate.plan.runs import plan
from ablate.spec.loading import load_spec
from tests.ablate import faults
from tests.ablate.conftest import tiny_study

pytestmark = [pytest.mark.sim]


@pytest.fixture
def tiny_run(write_yaml):
    spec = load_spec(write_yaml("s.yaml", tiny_study(seeds=[0])), ["train.epochs=4"])
    return next(r for r in plan(spec) if r.variant == "ours")


def test_run_one_streams_train_and_eval_events(tiny_run, workdir) -> None:
    events: list[dict] = []
    result = run_one(
        tiny_run, run_dir=workdir.run_dir(tiny_run.run_key), cache_dir=workdir.data_dir,
        emit=events.append,
    )  # fmt: skip
    assert result.epochs == 4 and result.resumed_from_epoch == 0
    assert result.checkpoint and result.checkpoint.endswith("latest.ckpt")
    kinds = [e["type"] for e in events]
    assert kinds[0] == "started"
    train = [e for e in events if e["type"] == "train"]
    assert [e["step"] for e in train] == [1, 2, 3, 4]
    assert {"loss", "loss_diff", "loss_future", "lr"} <= set(train[0]["metrics"])
    evals = [e for e in events if e["type"] == "eval"]
    assert [e["step"] for e in evals] == [2, 4]
    assert evals[0]["episodes"] == {"drawer-open-v3": 1}
    row = evals[0]["rows"][0]
    assert row["task"] == "drawer-open-v3" and row["eval_seed"] == 100_000 and row["steps"] <= 40
    mechanism = evals[-1]["mechanism"]  # what each part does, beside every evaluation
    assert {"gate", "film_rel", "trend_effect", "future_probe_r2", "latency_ms"} <= set(mechanism)
    assert 0 < mechanism["gate"] < 1


def test_resume_replays_the_journal_up_to_the_checkpoint(tiny_run, workdir, monkeypatch) -> None:
    run_dir = workdir.run_dir(tiny_run.run_key)
    first: list[dict] = []
    monkeypatch.setattr(worker, "EPOCH_HOOKS", [faults.hook(faults.Fault(epoch=3))])
    with pytest.raises(RuntimeError, match="fault injected at epoch 3"):
        run_one(tiny_run, run_dir=run_dir, cache_dir=workdir.data_dir, emit=first.append)
    monkeypatch.setattr(worker, "EPOCH_HOOKS", [])
    # Epoch 3 was trained and logged, but the checkpoint (every 2 epochs) is from epoch 2.
    assert [e["step"] for e in first if e["type"] == "train"] == [1, 2, 3]
    second: list[dict] = []
    result = run_one(tiny_run, run_dir=run_dir, cache_dir=workdir.data_dir, emit=second.append)
    assert result.resumed_from_epoch == 2
    replayed = [(e["type"], e["step"]) for e in second if e.get("replayed")]
    assert replayed == [("train", 1), ("train", 2), ("eval", 2)]
    fresh = [e["step"] for e in second if e["type"] == "train" and not e.get("replayed")]
    assert fresh == [3, 4]
    assert all(e["resumed_from"] == 2 for e in second if e["type"] == "train")
    # The journal now holds exactly one complete history.
    steps = [(e["type"], e["step"]) for e in Journal(run_dir / "events.jsonl").keep_until(99)]
    assert steps == [
        ("train", 1),
        ("train", 2),
        ("eval", 2),
        ("train", 3),
        ("train", 4),
        ("eval", 4),
    ]


def test_fault_spec_of_the_test_hook() -> None:
    text = "dp3:3:exit, ours"
    assert faults.parse(text, "dp3") == faults.Fault(3, "exit")
    assert faults.parse(text, "ours") == faults.Fault(1, "raise")
    assert faults.parse(text, "other") is None
    assert faults.parse("", "dp3") is None


def test_production_code_honours_no_fault_variable(tiny_run, workdir, monkeypatch) -> None:
    """The old ABLATE_FAULT_INJECT (or any environment) cannot kill a production run."""
    monkeypatch.setenv("ABLATE_FAULT_INJECT", f"{tiny_run.variant}:1:exit")
    assert worker.EPOCH_HOOKS == []
    result = run_one(tiny_run, run_dir=workdir.run_dir("nofault"), cache_dir=workdir.data_dir)
    assert result.epochs == tiny_run.train.epochs


def test_mixed_training_end_to_end_through_the_worker(write_yaml, workdir) -> None:
    """One policy over two tasks with the shared task embedding, stride-4 anchors and a
    task-conditioned trend pathway: trained, evaluated on every task with its own task id, and
    checkpointed, through the same worker as per-task runs."""
    from core_policy.train import load_checkpoint_state, load_policy

    spec = load_spec(
        write_yaml(
            "mixed.yaml",
            tiny_study(
                training="mixed", tasks=["drawer-open-v3", "button-press-topdown-v3"], seeds=[0]
            ),
        ),
        ["train.epochs=2", "train.anchor_stride=4", "eval.every_epochs=2"],
    )
    run = next(r for r in plan(spec) if r.variant == "ours")
    assert run.policy.task_embedding.n_tasks == 2 and run.policy.trend.task_conditioned
    events: list[dict] = []
    result = run_one(
        run, run_dir=workdir.run_dir(run.run_key), cache_dir=workdir.data_dir, emit=events.append
    )
    assert result.epochs == 2
    (final,) = [e for e in events if e["type"] == "eval"]
    assert final["episodes"] == {"drawer-open-v3": 1, "button-press-topdown-v3": 1}
    assert {r["task"] for r in final["rows"]} == {"drawer-open-v3", "button-press-topdown-v3"}
    state = load_checkpoint_state(result.checkpoint)
    assert state["epoch"] == 2 and state["policy_config"]["task_embedding"]["n_tasks"] == 2
    assert load_policy(result.checkpoint).cfg.trend.task_conditioned


def test_a_worker_process_reuses_the_evaluators_of_its_last_run(tiny_run, workdir) -> None:
    """The second run of a process gets the first run's evaluator (no env rebuilt) and the same
    episodes as a run that builds its own; after a failed run nothing is kept."""
    from ablate.execution.evaluators import POOL

    def evals(run_dir: str) -> list[dict]:
        events: list[dict] = []
        run_one(tiny_run, run_dir=workdir.root / run_dir, cache_dir=workdir.data_dir,
                emit=events.append)  # fmt: skip
        return [e for e in events if e["type"] == "eval"]

    POOL.clear()
    first = evals("a")
    (pooled,) = POOL.held().values()
    envs = list(pooled._envs)
    assert envs, "the evaluator keeps its envs"
    second = evals("b")
    assert POOL.held() and next(iter(POOL.held().values())) is pooled
    assert pooled._envs == envs  # the same env objects: nothing rebuilt
    assert [e["rows"] for e in second] == [e["rows"] for e in first]  # first: freshly built

    def fail_after_an_evaluation(run, epoch: int) -> None:
        if epoch == 3:  # the pooled evaluator was taken and used at epoch 2
            raise RuntimeError("boom")

    hooks = list(worker.EPOCH_HOOKS)
    worker.EPOCH_HOOKS.append(fail_after_an_evaluation)
    try:
        with pytest.raises(RuntimeError, match="boom"):
            evals("c")
    finally:
        worker.EPOCH_HOOKS[:] = hooks
    assert POOL.held() == {}


def test_a_run_stopped_in_its_final_evaluation_redoes_only_that_evaluation(
    tiny_run, workdir, monkeypatch
) -> None:
    """The final checkpoint is written before the final evaluation: a run stopped half-way
    through that evaluation resumes at the last epoch, trains nothing, evaluates once more,
    and ends with the episode rows and final loss of a run that was never stopped."""
    import core_policy.evaluate as evaluation

    whole: list[dict] = []
    run_one(tiny_run, run_dir=workdir.root / "whole", cache_dir=workdir.data_dir, emit=whole.append)

    real = evaluation.evaluate
    calls = {"n": 0}

    def stopped_in_the_final_evaluation(*args, **kwargs):
        calls["n"] += 1
        for i, record in enumerate(real(*args, **kwargs)):
            if calls["n"] == 2 and i == 0:  # epoch 4's evaluation (the second): mid-way
                raise KeyboardInterrupt("stopped during the final evaluation")
            yield record

    run_dir = workdir.root / "stopped"
    first: list[dict] = []
    monkeypatch.setattr(evaluation, "evaluate", stopped_in_the_final_evaluation)
    with pytest.raises(KeyboardInterrupt):
        run_one(tiny_run, run_dir=run_dir, cache_dir=workdir.data_dir, emit=first.append)
    monkeypatch.setattr(evaluation, "evaluate", real)
    assert [e["step"] for e in first if e["type"] == "eval"] == [2]

    second: list[dict] = []
    result = run_one(tiny_run, run_dir=run_dir, cache_dir=workdir.data_dir, emit=second.append)
    assert result.resumed_from_epoch == 4  # not 2: the epochs 3 and 4 are not trained again
    assert [e["step"] for e in second if e["type"] == "train" and not e.get("replayed")] == []
    fresh = [e for e in second if e["type"] == "eval" and not e.get("replayed")]
    assert [e["step"] for e in fresh] == [4]

    def final(events: list[dict]) -> tuple:
        (ev,) = [e for e in events if e["type"] == "eval" and e["step"] == 4]
        (tr,) = [e for e in events if e["type"] == "train" and e["step"] == 4]
        return ev["rows"], tr["metrics"]["loss"]

    assert final(second) == final(whole)
    steps = [(e["type"], e["step"]) for e in Journal(run_dir / "events.jsonl").keep_until(99)]
    assert steps == [(e["type"], e["step"]) for e in whole if e["type"] != "started"]
