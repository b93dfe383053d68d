"""specs/act.yaml through the worker: a tiny derived spec (extends the shipped one) trains and
evaluates ACT and ACT + Trend end to end on the embedded MetaWorld benchmark."""

from __future__ import annotations

from pathlib import Path

import pytest

from ablate.execution.worker import run_one
from ablate.plan.runs import plan
from ablate.spec.loading import load_spec
from tests.ablate.conftest import TINY_STUDY

pytestmark = [pytest.mark.sim]

ACT_SPEC = Path(__file__).resolve().parents[3] / "specs" / "act.yaml"

# Only sizes shrink; the variants, backbone and protocol are the shipped spec's.
TINY_ACT_STUDY = {
    "extends": str(ACT_SPEC),
    "name": "tiny-act",
    "benchmark": TINY_STUDY["benchmark"],
    "tasks": ["drawer-open-v3"],
    "seeds": [0],
    "policy": {
        "encoder": TINY_STUDY["policy"]["encoder"],
        "trend": TINY_STUDY["policy"]["trend"],
        "act": {
            "d_model": 32,
            "n_heads": 4,
            "enc_layers": 1,
            "dec_layers": 1,
            "cvae_layers": 1,
            "ff_dim": 64,
        },
    },
    "train": {"epochs": 2, "batch_size": 32, "warmup_steps": 2},
    "data": {"demos": 2},
    "eval": {"every_epochs": 2, "episodes": 1, "max_steps": 40, "n_envs": 1},
}


def test_tiny_act_study_runs_through_the_worker(write_yaml, workdir) -> None:
    spec = load_spec(write_yaml("act.yaml", TINY_ACT_STUDY))
    runs = {r.variant: r for r in plan(spec)}
    assert set(runs) == {"act", "act_trend"} and spec.baseline == "act"
    assert runs["act"].policy.backbone == "act" and not runs["act"].policy.trend.enabled
    assert runs["act_trend"].policy.trend.enabled
    assert runs["act"].run_key != runs["act_trend"].run_key
    for name, run in runs.items():
        events: list[dict] = []
        result = run_one(
            run, run_dir=workdir.run_dir(run.run_key), cache_dir=workdir.data_dir,
            emit=events.append,
        )  # fmt: skip
        assert result.epochs == 2, name
        train = [e for e in events if e["type"] == "train"]
        assert {"loss", "loss_action", "loss_kl", "loss_future"} <= set(train[0]["metrics"])
        evals = [e for e in events if e["type"] == "eval"]
        assert [e["step"] for e in evals] == [2]
        assert evals[0]["episodes"] == {"drawer-open-v3": 1}
        assert evals[0]["rows"][0]["steps"] <= 40
