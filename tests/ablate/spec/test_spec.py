"""Spec loading: extends/--set merging, auto-filled fields, and one message per kind of mistake."""

from __future__ import annotations

import copy
from pathlib import Path
from typing import Any

import pytest

from ablate.spec.loading import load_spec, resolve_variants
from ablate.spec.models import SpecError
from tests.ablate.conftest import fake_study
from tests.tiny import PLANNING_POLICY

pytestmark = pytest.mark.fast

BASE: dict[str, Any] = fake_study(policy={**PLANNING_POLICY, "trend": {"offsets": [2, 4]}})


def study(**changes: Any) -> dict[str, Any]:
    out = copy.deepcopy(BASE)
    out["name"] = "demo"
    out.update(changes)
    return out


@pytest.fixture
def base_file(write_yaml) -> Path:
    return write_yaml("base/common.yaml", BASE)


def test_extends_merges_dicts_and_replaces_lists(fake_benchmark, write_yaml, base_file) -> None:
    path = write_yaml(
        "study.yaml",
        "extends: base/common.yaml\nname: demo\nseeds: [7]\n"
        "policy: {trend: {offsets: [5]}}\ntrain: {lr: 0.0003}\n",
    )
    spec = load_spec(path)
    assert spec.seeds == (7,)  # replaced
    assert spec.tasks == ("reach-v3", "push-v3")  # inherited
    assert spec.policy.trend.offsets == (5,)  # list replaced, not appended
    assert spec.policy.unet.down_dims == (16, 32)  # sibling keys of a merged dict survive
    assert spec.train.lr == 3e-4 and spec.train.epochs == 4


def test_set_overrides_after_merging(fake_benchmark, write_yaml, base_file) -> None:
    path = write_yaml("study.yaml", "extends: base/common.yaml\nname: demo\n")
    spec = load_spec(
        path, ["train.epochs=6", "seeds=[3, 4, 5]", "variants.1.diff.policy.trend.lambda_future=0"]
    )
    assert spec.train.epochs == 6
    assert spec.seeds == (3, 4, 5)
    assert spec.variants[1].diff.policy == {"trend": {"lambda_future": 0}}


def test_variants_are_merged_and_revalidated(fake_benchmark, write_yaml) -> None:
    spec = load_spec(write_yaml("s.yaml", study(training="mixed")))
    resolved = resolve_variants(spec)
    assert resolved["dp3"].policy.trend.enabled is False
    assert resolved["ours"].policy.trend.offsets == (2, 4)  # base kept under the diff
    # Auto-filled: dims from the benchmark, task embedding from the training mode.
    assert resolved["ours"].policy.task_embedding.n_tasks == 2
    assert resolved["ours"].policy.state_dim == 9 and resolved["ours"].policy.action_dim == 4
    per_task = resolve_variants(load_spec(write_yaml("p.yaml", study())))
    assert per_task["ours"].policy.task_embedding.n_tasks == 0


BAD_VARIANT = {"name": "ours", "diff": {"policy": {"trend": {"offsetz": [5]}}}}
MALFORMED: list[tuple[str, Any, list[str]]] = [
    ("unknown top-level key", study(epochs=3), ["epochs", "unknown key", "expected one of"]),
    (
        "unknown nested key",
        study(policy={"unet": {"down_dim": [16]}}),
        ["policy.unet.down_dim", "unknown key", "down_dims"],
    ),
    (
        "unknown variant field",
        study(variants=[BASE["variants"][0], BAD_VARIANT]),
        ["variants[1].diff.policy.trend.offsetz", "in variant 'ours'", "unknown key", "offsets"],
    ),
    (
        "unknown diff section",
        study(variants=[{"name": "dp3", "diff": {"eval": {"episodes": 3}}}, {"name": "ours"}]),
        ["variants[0].diff.eval", "expected one of: policy, train, data"],
    ),
    (
        "duplicate variant names",
        study(variants=[{"name": "dp3"}, {"name": "ours"}, {"name": "dp3"}]),
        ["variants[2].name", "duplicate variant name", "'dp3'"],
    ),
    ("empty tasks", study(tasks=[]), ["tasks", "at least one entry"]),
    ("empty seeds", study(seeds=[]), ["seeds", "at least one entry"]),
    ("duplicate seeds", study(seeds=[1, 1]), ["seeds[1]", "duplicate entry"]),
    ("baseline not a variant", study(baseline="dp4"), ["baseline", "must be one of", "'dp4'"]),
    ("method not a variant", study(method="mtg"), ["method", "must be one of", "'mtg'"]),
    (
        "unknown task",
        study(tasks=["reach-v3", "psh-v3"]),
        ["tasks[1]", "unknown task for benchmark 'fake'", "did you mean push-v3", "'psh-v3'"],
    ),
    ("wrong type", study(train={"lr": "fast"}), ["train.lr", "valid number", "'fast'"]),
    ("bad literal", study(training="mix"), ["training", "'per_task' or 'mixed'", "'mix'"]),
    (
        "bad checkpoint rule",
        study(eval={"checkpoint": "best5"}),
        ["eval.checkpoint", "unknown checkpoint rule", "best_k_mean:K"],
    ),
    (
        "checkpoint epoch never evaluated",
        study(eval={"every_epochs": 2, "checkpoint": "epoch:3"}),
        ["eval.checkpoint", "evaluated at epochs [2, 4], not at 3"],
    ),
    (
        "best-k needs k evaluations",
        study(eval={"every_epochs": 2, "checkpoint": "best_k_mean:5"}),
        ["eval.checkpoint", "only 2 evaluations"],
    ),
    (
        "cross-field error in a variant",
        study(
            variants=[
                {"name": "dp3", "diff": {"policy": {"unet": {"n_groups": 3}}}},
                {"name": "ours"},
            ]
        ),
        ["variants[0].diff.policy.unet", "divisible by n_groups=3"],
    ),
    ("seed set by hand", study(train={"seed": 3}), ["train.seed", "set per run from `seeds`"]),
    (
        "auto field contradicted",
        study(policy={"task_embedding": {"n_tasks": 5}}),
        ["policy.task_embedding.n_tasks", "set automatically to 0", "training: per_task"],
    ),
    ("out of range", study(eval={"episodes": 0}), ["eval.episodes", "greater than or equal to 1"]),
    ("bad name", study(name="my study"), ["name", "invalid study name", "'my study'"]),
    (
        "unknown benchmark",
        study(benchmark={"name": "nope"}),
        ["benchmark.name", "unknown benchmark", "'nope'"],
    ),
    ("not a mapping", "- a\n- b\n", ["a spec must be a mapping"]),
    ("duplicate YAML key", "name: a\nname: b\n", ["duplicate key 'name'", "line 2"]),
    ("invalid YAML", "name: [a, b\n", ["invalid YAML at line"]),
    ("unsafe YAML tag", "name: !!python/object:os.system x\n", ["invalid YAML", "constructor"]),
]


@pytest.mark.parametrize(
    ("content", "expected"), [m[1:] for m in MALFORMED], ids=[m[0] for m in MALFORMED]
)
def test_malformed_specs_name_file_path_value(
    fake_benchmark, write_yaml, content, expected
) -> None:
    path = write_yaml("bad.yaml", content)
    with pytest.raises(SpecError) as info:
        load_spec(path)
    message = str(info.value)
    assert "bad.yaml" in message
    for part in expected:
        assert part in message, f"{part!r} not in:\n{message}"


def test_errors_point_at_the_file_that_set_the_key(fake_benchmark, write_yaml) -> None:
    write_yaml("base/common.yaml", {**BASE, "train": {"lr": -1}})
    path = write_yaml("study.yaml", "extends: base/common.yaml\nname: demo\n")
    with pytest.raises(
        SpecError, match=r"base/common.yaml: train.lr: .*greater than 0.*\(got -1\)"
    ):
        load_spec(path)


def test_extends_errors(fake_benchmark, write_yaml) -> None:
    missing = write_yaml("a.yaml", "extends: nowhere.yaml\nname: a\n")
    with pytest.raises(SpecError, match=r"a.yaml: extends: no such file \(got 'nowhere.yaml'\)"):
        load_spec(missing)
    write_yaml("x.yaml", "extends: y.yaml\n")
    write_yaml("y.yaml", "extends: x.yaml\n")
    with pytest.raises(SpecError, match="circular extends"):
        load_spec(missing.parent / "x.yaml")


def test_bad_overrides(fake_benchmark, write_yaml) -> None:
    path = write_yaml("s.yaml", study())
    with pytest.raises(SpecError, match=r"expected KEY\.PATH=VALUE"):
        load_spec(path, ["train.epochs"])
    with pytest.raises(SpecError, match=r"--set: train.epochs: .*valid integer.*'many'"):
        load_spec(path, ["train.epochs=many"])
    with pytest.raises(SpecError, match="no such key"):
        load_spec(path, ["seeds.5.x=1"])


def test_shipped_specs_are_valid() -> None:
    """Every spec in specs/ loads against the real benchmark (tasks, dims, rules)."""
    specs = sorted(Path(__file__).resolve().parents[3].joinpath("specs").glob("*.yaml"))
    assert {p.stem for p in specs} >= {"quickstart", "main", "guidance", "offsets", "injection"}
    for path in specs:
        spec = load_spec(path)
        resolved = resolve_variants(spec)
        assert spec.baseline in resolved and spec.method in resolved


def test_an_image_policy_needs_a_benchmark_that_renders(write_yaml) -> None:
    """Said at load time, where the observation was chosen (not in the first training batch,
    after the demos were built); with image_size set the same spec loads."""
    spec = {
        "name": "images",
        "benchmark": {"name": "metaworld", "options": {"n_points": 64}},
        "tasks": ["reach-v3"],
        "seeds": [0],
        "baseline": "dp3",
        "method": "dp",
        "policy": {**PLANNING_POLICY, "trend": {"enabled": False}},
        "variants": [
            {"name": "dp3"},
            {"name": "dp", "diff": {"policy": {"encoder": {"observation": "image"}}}},
        ],
    }
    with pytest.raises(SpecError) as err:
        load_spec(write_yaml("images.yaml", spec))
    message = str(err.value)
    assert "variants[1].diff.policy.encoder.observation" in message
    assert "renders none (set benchmark.options.image_size" in message
    spec["benchmark"]["options"]["image_size"] = 32
    assert resolve_variants(load_spec(write_yaml("images.yaml", spec)))["dp"]
