"""Finished runs' timings as the cost estimate reads them from a real sqlite MLflow store."""

from __future__ import annotations

from pathlib import Path

from ablate import vocab
from ablate.plan.runs import plan
from ablate.spec.loading import load_spec
from ablate.tracking.timings import finished_runs, param_value
from ablate.tracking.tracker import Tracker
from ablate.workdir import Workdir
from core_policy.config import PolicyConfig
from tests.ablate.tracking.test_tracking import SPEC


def test_finished_originals_carry_their_times_and_identity(
    fake_benchmark, write_yaml, tmp_path: Path
) -> None:
    spec = load_spec(write_yaml("a.yaml", SPEC))
    runs = plan(spec)
    wd = Workdir.resolve(tmp_path / "wd")
    tracker = Tracker(wd)
    exp_id, parent_id = tracker.begin_study(spec)
    done = tracker.start_run(exp_id, parent_id, runs[1], None, attempt=1)
    tracker.log_metrics(done, {"time/train_s": 50.0, "time/eval_s": 7.0, "time/run_s": 60.0}, 0)
    tracker.finish_run(done, None, resumed_from=1)
    tracker.start_run(exp_id, parent_id, runs[0], None, attempt=1)  # still running
    finished, measured = finished_runs(wd)
    assert finished == {runs[1].run_key}
    (m,) = measured
    assert (m.run_key, m.train_s, m.eval_s, m.resumed_from_epoch) == (runs[1].run_key, 50, 7, 1)
    assert m.cpus == 1.0  # every run records the CPUs it was granted (vocab.TAG_CPUS)
    assert PolicyConfig.model_validate(m.identity["policy"]) == runs[1].policy
    assert m.identity["seed"] == 0 and m.identity["tasks"] == ["reach-v3"]
    assert tracker.client.get_run(done).data.tags[vocab.TAG_CPUS] == "1.0"


def test_param_values_read_back() -> None:
    assert [param_value(v) for v in ("True", "False", "None", "3", "0.0003", "[5, 10]")] == [
        True, False, None, 3, 0.0003, [5, 10],
    ]  # fmt: skip
    assert param_value("bottleneck") == "bottleneck"
