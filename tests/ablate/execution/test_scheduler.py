"""End to end through real Ray and a real sqlite MLflow store, on tiny real MetaWorld runs."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from mlflow.tracking import MlflowClient

from ablate import vocab
from ablate.code_identity import run_environment
from ablate.execution.outcome import slot_of
from ablate.execution.scheduler import run_study
from ablate.plan.runs import CODE_VERSION, plan
from ablate.report.build import make_report
from ablate.spec.loading import load_spec
from ablate.tracking.snapshot import completed_study
from tests.ablate.conftest import tiny_study

pytestmark = [pytest.mark.ray, pytest.mark.sim]


@pytest.fixture(autouse=True)
def armory(ray_cluster):
    """The suite's Ray (tests/conftest.py) and its fault armory, disarmed after each test."""
    return ray_cluster


def _children(client: MlflowClient, study: str) -> list:
    exp = client.get_experiment_by_name(study)
    flt = f"tags.`{vocab.TAG_KIND}` = '{vocab.KIND_RUN}'"
    return client.search_runs([exp.experiment_id], flt)


def _parent(client: MlflowClient, study: str):
    exp = client.get_experiment_by_name(study)
    (parent,) = client.search_runs(
        [exp.experiment_id], f"tags.`{vocab.TAG_KIND}` = '{vocab.KIND_STUDY}'"
    )
    return parent


def test_study_lifecycle_train_cache_and_copy(write_yaml, workdir) -> None:
    spec = load_spec(write_yaml("a.yaml", tiny_study(name="alpha")))
    runs = plan(spec)
    out = run_study(spec, runs, workdir, max_parallel=2)
    assert out.ok and out.count("finished") == 4

    client = MlflowClient(workdir.tracking_uri)
    children = _children(client, "alpha")
    assert sorted((c.data.tags[vocab.TAG_VARIANT], c.data.tags[vocab.TAG_SEED]) for c in children) == [
        ("dp3", "0"), ("dp3", "1"), ("ours", "0"), ("ours", "1"),
    ]  # fmt: skip
    parent = _parent(client, "alpha")
    assert parent.info.status == "FINISHED"
    by_key = {r.run_key: r for r in runs}
    for child in children:
        tags = child.data.tags
        run = by_key[tags[vocab.TAG_RUN_KEY]]
        assert child.info.status == "FINISHED"
        assert tags["mlflow.parentRunId"] == parent.info.run_id
        phases = {k for k in child.data.metrics if k.startswith(vocab.METRIC_PHASE_PREFIX)}
        assert {"time/demos_s", "time/train_s", "time/eval_s", vocab.METRIC_RUN_SECONDS} <= phases
        assert (tags[vocab.TAG_STUDY], tags[vocab.TAG_AXIS], tags[vocab.TAG_TASK]) == (
            "alpha",
            "guidance",
            "drawer-open-v3",
        )
        assert (tags[vocab.TAG_VARIANT], int(tags[vocab.TAG_SEED])) == (run.variant, run.seed)
        assert int(tags[vocab.TAG_PARAMS]) == run.params and tags[vocab.TAG_KIND] == vocab.KIND_RUN
        loss = client.get_metric_history(child.info.run_id, "loss")
        assert sorted(m.step for m in loss) == [1, 2, 3, 4]
        success = client.get_metric_history(child.info.run_id, "eval/success/drawer-open-v3")
        assert sorted(m.step for m in success) == [2, 4]
        latency = client.get_metric_history(child.info.run_id, "mech/latency_ms")
        assert sorted(m.step for m in latency) == [2, 4]  # the mechanism probe, per evaluation
        artifacts = {a.path for a in client.list_artifacts(child.info.run_id)}
        assert {
            vocab.ARTIFACT_CONFIG,
            vocab.ARTIFACT_EPISODES_DIR,
            vocab.ARTIFACT_CHECKPOINT_DIR,
        } <= artifacts
        # What it trained with, from the worker: code, numerics digest, commit, libraries.
        assert {k.removeprefix(vocab.TAG_ENV_PREFIX): v for k, v in tags.items()
                if k.startswith(vocab.TAG_ENV_PREFIX)} == run_environment()  # fmt: skip

    # The store's sqlite file alone shows the study complete (what a second invocation reads
    # without importing MLflow), run for run; a changed spec digest is not complete.
    ids = {slot_of(r): c.info.run_id for c in children for r in runs
           if r.run_key == c.data.tags[vocab.TAG_RUN_KEY]}  # fmt: skip
    digest = vocab.spec_digest(spec)
    assert completed_study(workdir.tracking_uri, "alpha", [slot_of(r) for r in runs], digest) == ids
    assert completed_study(workdir.tracking_uri, "alpha", list(ids), "other digest") is None
    assert completed_study(workdir.tracking_uri, "nope", list(ids), digest) is None
    assert completed_study("http://127.0.0.1:1", "alpha", list(ids), digest) is None

    # Second invocation: every key is FINISHED, nothing trains, no new MLflow runs, and the
    # no-op adds no invocation to the study's record.
    again = run_study(spec, plan(spec), workdir, max_parallel=2)
    assert again.count("cached") == 4 and again.count("finished") == 0
    assert {o.mlflow_run_id for o in again.outcomes} == set(ids.values())
    assert len(_children(client, "alpha")) == 4

    # The report's provenance names what it stands on: the spec as run, the code, every run
    # key, the wall time of the invocation that did the work, the commands and the machine.
    spec_path = workdir.root.parent / "a.yaml"
    report = make_report(str(spec_path), workdir.tracking_uri, workdir.root / "report")
    prov = json.loads((report.out_dir / "provenance.json").read_text())
    assert prov["run_keys"] == sorted(r.run_key for r in runs)
    assert prov["spec"]["digest"] == prov["spec"]["digest_at_run"] and prov["spec"]["matches_run"]
    assert prov["code"]["code_version"] == CODE_VERSION
    assert prov["runs"]["code"]["git_commit"] == {run_environment()["git_commit"]: 4}
    assert prov["runs"]["code"]["code_version"] == {CODE_VERSION: 4}
    assert len(prov["wall_time"]["invocations_s"]) == 1
    assert prov["wall_time"]["study_s"] == pytest.approx(
        sum(prov["wall_time"]["invocations_s"]), abs=0.2
    )
    assert prov["wall_time"]["runs_total_s"] > 0 and prov["commands"]["run"]
    wall = prov["wall_time"]  # two at a time: busy for less than the runs' sum, more than half
    assert wall["runs_total_s"] / 2 - 1 <= wall["busy_s"] <= wall["runs_total_s"] + 1
    assert prov["design"] == {"checkpoint_rule": spec.eval.checkpoint, "tasks": ["drawer-open-v3"],
                              "seeds": [0, 1], "episodes_per_evaluation": 1}  # fmt: skip
    assert prov["machine"]["cpus"] and prov["runs"]["status"] == {"FINISHED": 4}

    # Another study in the same work directory: equal configs are copied, not trained.
    other = tiny_study(name="beta", seeds=[0])
    other["variants"] = [*other["variants"], {"name": "bottleneck", "axis": "injection",
                                              "diff": {"policy": {"trend": {"injection": "bottleneck"}}}}]  # fmt: skip
    beta = load_spec(write_yaml("b.yaml", other))
    out = run_study(beta, plan(beta), workdir)
    assert out.count("cached") == 3 and out.count("finished") == 0
    copies = {c.data.tags[vocab.TAG_VARIANT]: c for c in _children(client, "beta")}
    assert set(copies) == {"dp3", "ours", "bottleneck"}
    source = {c.data.tags[vocab.TAG_RUN_KEY]: c.info.run_id for c in children}
    for copy in copies.values():
        assert copy.info.status == "FINISHED" and copy.data.tags[vocab.TAG_SOURCE_STUDY] == "alpha"
        assert copy.data.tags[vocab.TAG_SOURCE_RUN] == source[copy.data.tags[vocab.TAG_RUN_KEY]]
        assert "eval/success/drawer-open-v3" in copy.data.metrics
        assert copy.data.tags[vocab.TAG_GIT_COMMIT] == run_environment()["git_commit"]

    # A run that is not FINISHED any more (here KILLED) sends the next invocation down the
    # MLflow path again.
    client.set_terminated(children[0].info.run_id, status="KILLED")
    assert completed_study(workdir.tracking_uri, "alpha", list(ids), digest) is None


def test_a_failing_run_does_not_stop_the_others(write_yaml, workdir, armory) -> None:
    spec = load_spec(write_yaml("f.yaml", tiny_study(name="faulty", seeds=[0])))
    armory.arm("dp3:1")
    out = run_study(spec, plan(spec), workdir, retries=1)
    status = {o.run.variant: o.status for o in out.outcomes}
    assert status == {"dp3": "failed", "ours": "finished"} and not out.ok

    client = MlflowClient(workdir.tracking_uri)
    runs = {c.data.tags[vocab.TAG_VARIANT]: c for c in _children(client, "faulty")}
    failed = runs["dp3"]
    assert failed.info.status == "FAILED"
    assert "RuntimeError: fault injected at epoch 1" in failed.data.tags[vocab.TAG_ERROR]
    assert failed.data.tags[vocab.TAG_ATTEMPTS] == "2"  # retried once, failed again
    assert _parent(client, "faulty").info.status == "FAILED"

    # Fixed: the FAILED run is retried (same MLflow run), the finished one is not touched.
    armory.disarm()
    out = run_study(spec, plan(spec), workdir)
    assert {o.run.variant: o.status for o in out.outcomes} == {"dp3": "finished", "ours": "cached"}
    after = {c.data.tags[vocab.TAG_VARIANT]: c for c in _children(client, "faulty")}
    assert after["dp3"].info.run_id == failed.info.run_id
    assert after["dp3"].info.status == "FINISHED"
    assert _parent(client, "faulty").info.status == "FINISHED"


def test_retries_resume_from_the_last_checkpoint(write_yaml, workdir, armory) -> None:
    """A transient failure after the epoch-2 checkpoint: `--retries 1` relaunches the run, which
    resumes at epoch 2 (not from scratch) and ends with one complete history."""
    raw = tiny_study(name="retried", seeds=[0])
    raw["variants"], raw["method"] = raw["variants"][:1], "dp3"  # dp3 only
    raw["train"]["epochs"] = 4  # evaluated (and checkpointed) every 2 epochs
    spec = load_spec(write_yaml("r.yaml", raw))
    armory.arm("dp3:3:once")
    out = run_study(spec, plan(spec), workdir, retries=1)
    assert out.ok and [o.status for o in out.outcomes] == ["finished"]
    client = MlflowClient(workdir.tracking_uri)
    (run,) = _children(client, "retried")
    assert run.data.tags[vocab.TAG_ATTEMPTS] == "2"
    assert run.data.tags[vocab.TAG_RESUMED_FROM] == "2"
    loss = [m.step for m in client.get_metric_history(run.info.run_id, "loss")]
    assert sorted(loss) == [1, 2, 3, 4]  # every epoch exactly once across both attempts


def test_a_crashed_worker_is_relaunched_then_a_failed_run(write_yaml, workdir, armory) -> None:
    """A worker process that dies (an OOM kill, a crash) is the machine's failure: the run is
    relaunched from its checkpoint without --retries, up to INFRA_RETRIES times (dp3 dies once,
    then finishes, its metrics logged once each); one that dies every time then fails (ours)."""
    from ablate.execution.failures import INFRA_RETRIES

    spec = load_spec(write_yaml("c.yaml", tiny_study(name="crash", seeds=[0])), ["train.epochs=2"])
    armory.arm("ours:1:exit, dp3:1:exit-once")
    out = run_study(spec, plan(spec), workdir)
    status = {o.run.variant: (o.status, o.detail) for o in out.outcomes}
    assert status["dp3"][0] == "finished"
    assert status["ours"][0] == "failed" and "worker died" in status["ours"][1]
    client = MlflowClient(workdir.tracking_uri)
    runs = {c.data.tags[vocab.TAG_VARIANT]: c for c in _children(client, "crash")}
    assert runs["ours"].data.tags[vocab.TAG_ATTEMPTS] == str(1 + INFRA_RETRIES)
    assert runs["dp3"].data.tags[vocab.TAG_ATTEMPTS] == "2"
    history = client.get_metric_history(runs["dp3"].info.run_id, "loss")
    assert sorted(m.step for m in history) == [1, 2]


def test_dataset_errors_fail_the_runs_that_need_it(write_yaml, workdir, tmp_path: Path) -> None:
    """A dataset-only benchmark pointing at a file that disappears after planning."""
    from core_policy.synthetic import make_synthetic_dataset

    path = make_synthetic_dataset(tmp_path / "demo.zarr", n_episodes=2, length=20, n_points=64)
    raw = tiny_study(name="zarrgone", seeds=[0], tasks=["synthetic-0"])
    raw["benchmark"] = {"name": "zarr", "options": {"path": str(path)}}
    raw["variants"] = raw["variants"][:1]
    raw["method"] = "dp3"
    spec = load_spec(write_yaml("z.yaml", raw))
    runs = plan(spec)
    import shutil

    shutil.rmtree(path)
    out = run_study(spec, runs, workdir)
    (only,) = out.outcomes
    assert only.status == "failed" and "building the dataset failed" in only.detail
