"""What two variants change (ablate/plan/diff.py) and the report's table of it
(ablate/report/changes.py), on the fake benchmark: resolved configs, no store, no training."""

from __future__ import annotations

from typing import Any

import pytest

from ablate.plan.diff import diff_variants, diffs_against, flatten_config
from ablate.plan.runs import plan
from ablate.report.changes import changes_csv, changes_markdown, changes_table
from ablate.rules import ReportError
from ablate.spec.loading import load_spec
from core_policy.config import PolicyConfig
from tests.ablate.conftest import fake_study

pytestmark = pytest.mark.fast

VARIANTS: list[dict[str, Any]] = [
    {"name": "dp3", "axis": "guidance", "diff": {"policy": {"trend": {"enabled": False}}}},
    {"name": "ours", "axis": "guidance"},
    {"name": "plain", "axis": "kernels", "diff": {"policy": {"fast_kernels": False}}},
    {"name": "big", "axis": "size", "diff": {
        "policy": {"unet": {"down_dims": [32, 64], "step_embed_dim": 32}},
        "train": {"lr": 0.001, "batch_size": 16}}},
    {"name": "same", "axis": "size", "diff": {"policy": {"trend": {"enabled": True}}}},
]  # fmt: skip


@pytest.fixture
def spec(fake_benchmark, write_yaml):
    return load_spec(write_yaml("d.yaml", fake_study(name="d", seeds=[0], variants=VARIANTS)))


def test_flatten_keeps_the_fields_a_dump_leaves_out() -> None:
    flat = flatten_config(PolicyConfig())
    assert flat["fast_kernels"] is True  # a late field: out of model_dump at its default
    assert "fast_kernels" not in PolicyConfig().model_dump(mode="json")
    assert flat["trend.offsets"] == [5, 10, 15, 20] and flat["unet.down_dims"] == [512, 1024, 2048]


def test_diff_is_the_resolved_difference_with_parameter_counts(spec) -> None:
    d = diff_variants(spec, "ours", "big")
    assert [(c.key, c.a, c.b) for c in d.changes] == [
        ("policy.unet.down_dims", [16, 32], [32, 64]),
        ("policy.unet.step_embed_dim", 128, 32),
        ("train.batch_size", 8, 16),
        ("train.lr", 0.0001, 0.001),
    ]
    params = {r.variant: r.params for r in plan(spec)}  # the counts `ablate plan` shows
    assert (d.params_a, d.params_b) == (params["ours"], params["big"])
    assert d.params_delta == params["big"] - params["ours"]
    assert diff_variants(spec, "ours", "plain").changes[0].key == "policy.fast_kernels"
    assert diff_variants(spec, "ours", "same").changes == ()  # a diff restating the base
    with pytest.raises(ReportError, match=r"no variant 'bgi'.*did you mean big\?"):
        diff_variants(spec, "ours", "bgi")


def test_the_reports_changes_table(spec, monkeypatch) -> None:
    monkeypatch.setattr("ablate.report.changes.SHOWN", 2)
    table = changes_table(spec, "ours")
    assert table is not None
    assert [d.b for _, d in table.rows] == ["dp3", "plain", "big", "same"]
    md = changes_markdown(table)
    assert "| dp3 | guidance | `policy.trend.enabled`: true → false | " in md
    assert "2 more (`ablate diff d ours big`)" in md  # short: the rest is counted
    assert "| same | size | nothing: the same configuration (same run keys) | 0 |" in md
    rows = changes_csv(table).splitlines()
    assert rows[0] == "variant,axis,key,ours,value,params_delta"
    assert sum(r.startswith("big,size,") for r in rows) == 4  # the CSV has every key
    assert changes_table(spec, "DP3 (published)") is None  # no variant: no table
    assert [axis for axis, _ in diffs_against(spec, "dp3")][:1] == ["guidance"]
