"""Planning: run expansion and the content-hash identity (what changes a run key, what not)."""

from __future__ import annotations

import copy
from typing import Any

import pytest

import ablate.plan.runs as plan_mod
from ablate.plan.runs import plan
from ablate.spec.loading import load_spec
from ablate.vocab import MIXED
from core_policy.digest import canonical_json, sha256_of
from tests.ablate.conftest import FAKE_STUDY, fake_study

pytestmark = pytest.mark.fast

SPEC: dict[str, Any] = fake_study(
    name="keys",
    benchmark={"name": "fake", "options": {"n_points": 64}},
    variants=[
        *FAKE_STUDY["variants"],
        # Same resolved config as "ours": must share its key (trained once).
        {
            "name": "bottleneck",
            "axis": "injection",
            "diff": {"policy": {"trend": {"injection": "bottleneck"}}},
        },
    ],
)


@pytest.fixture
def keys_of(fake_benchmark, write_yaml):
    """keys_of(changes, overrides) -> {(variant, task, seed): run_key}."""

    def keys(changes: dict[str, Any] | None = None, overrides: list[str] | None = None) -> dict:
        raw = copy.deepcopy(SPEC)
        raw.update(changes or {})
        spec = load_spec(write_yaml("spec.yaml", raw), overrides or [])
        return {(r.variant, r.task, r.seed): r.run_key for r in plan(spec)}

    return keys


def test_expansion_and_params(fake_benchmark, write_yaml) -> None:
    runs = plan(load_spec(write_yaml("s.yaml", SPEC)))
    assert len(runs) == 3 * 2 * 2
    assert [(r.variant, r.task, r.seed) for r in runs[:4]] == [
        ("dp3", "reach-v3", 0), ("dp3", "reach-v3", 1), ("dp3", "push-v3", 0), ("dp3", "push-v3", 1),
    ]  # fmt: skip
    assert all(r.train.seed == r.seed for r in runs)
    by = {r.variant: r.params for r in runs}
    assert 0 < by["dp3"] < by["ours"] == by["bottleneck"]
    mixed = plan(load_spec(write_yaml("m.yaml", {**SPEC, "training": "mixed"})))
    assert len(mixed) == 3 * 2
    assert {r.task for r in mixed} == {MIXED}
    assert all(r.tasks == ("reach-v3", "push-v3") for r in mixed)
    assert all(r.policy.task_embedding.n_tasks == 2 for r in mixed)


def test_keys_are_deterministic_and_shared_by_equal_configs(keys_of) -> None:
    first = keys_of()
    assert first == keys_of()
    assert len(set(first.values())) == 2 * 2 * 2  # 12 runs, "bottleneck" == "ours"
    for task in ("reach-v3", "push-v3"):
        for seed in (0, 1):
            assert first[("ours", task, seed)] == first[("bottleneck", task, seed)]
            assert first[("ours", task, seed)] != first[("dp3", task, seed)]
    assert first[("ours", "reach-v3", 0)] != first[("ours", "reach-v3", 1)]
    assert first[("ours", "reach-v3", 0)] != first[("ours", "push-v3", 0)]


def test_names_and_reporting_choices_do_not_change_keys(keys_of) -> None:
    base = keys_of()
    renamed = keys_of(
        {"name": "other-study", "description": "words"},
        ["variants.1.axis=main", "eval.checkpoint=best_k_mean:2", "resources.cpus=2"],
    )
    assert set(base.values()) == set(renamed.values())
    variant_renamed = keys_of(overrides=["variants.1.name=mtg", "method=mtg"])
    assert variant_renamed[("mtg", "reach-v3", 0)] == base[("ours", "reach-v3", 0)]


IDENTITY_CHANGES = [
    ["policy.trend.offsets=[5, 10]"],
    ["policy.unet.kernel_size=3"],
    ["train.lr=0.0003"],
    ["train.epochs=6"],
    ["data.demos=3"],
    ["data.seed=1"],
    ["benchmark.options.n_points=128"],
    ["eval.episodes=2"],
    ["eval.seeds=[7, 17]"],
    ["eval.max_steps=50"],
    ["training=mixed"],
]


@pytest.mark.parametrize("change", IDENTITY_CHANGES, ids=[c[0] for c in IDENTITY_CHANGES])
def test_every_identity_field_changes_the_key(keys_of, change) -> None:
    base = keys_of()
    changed = keys_of(overrides=change)
    assert not set(base.values()) & set(changed.values())


def test_seeds_change_only_their_runs(keys_of) -> None:
    base = keys_of()
    more = keys_of({"seeds": [0, 1, 2]})
    assert all(more[k] == v for k, v in base.items())
    assert more[("ours", "reach-v3", 2)] not in base.values()


def test_code_version_is_part_of_the_key(keys_of, monkeypatch) -> None:
    base = keys_of()
    monkeypatch.setattr(plan_mod, "CODE_VERSION", plan_mod.CODE_VERSION + "-next")
    assert not set(base.values()) & set(keys_of().values())


def test_extends_and_inline_give_the_same_keys(fake_benchmark, write_yaml) -> None:
    inline = plan(load_spec(write_yaml("inline.yaml", SPEC)))
    write_yaml("base.yaml", {k: v for k, v in SPEC.items() if k not in ("name", "variants")})
    child = write_yaml(
        "child.yaml", {"extends": "base.yaml", "name": "x", "variants": SPEC["variants"]}
    )
    assert [r.run_key for r in plan(load_spec(child))] == [r.run_key for r in inline]


def test_identity_is_canonical_json() -> None:
    assert canonical_json({"b": 1, "a": [1, 2.5]}) == '{"a":[1,2.5],"b":1}'
    assert sha256_of({"a": 1, "b": 2}) == sha256_of({"b": 2, "a": 1})
    with pytest.raises(ValueError):  # NaN has no canonical JSON: never a silent digest
        sha256_of({"x": float("nan")})


def test_component_versions_enter_only_the_keys_that_use_them() -> None:
    """A component's version enters only the identity of configs that use it."""
    from ablate.plan import runs as runs_module
    from ablate.spec.models import BenchmarkSpec, DataSpec, EvalProtocol
    from core_policy.config import TrainConfig
    from core_policy.variants import GUIDANCE_VARIANTS, preset

    def ident(policy):
        args = (BenchmarkSpec(name="metaworld"), ("reach-v3",), DataSpec(), "d")
        return runs_module.identity(*args, policy, TrainConfig(), EvalProtocol(), 0)

    ours = preset("cpu_small")
    diffusion = preset("cpu_small", GUIDANCE_VARIANTS["diffusion_predictor"])
    assert "components" not in ident(ours)
    assert ident(diffusion)["components"] == {"diffusion_predictor": 2}
