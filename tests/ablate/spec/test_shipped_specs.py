"""The shipped specs: every one loads, and their variant diffs are the catalogue's own.

core_policy.variants is the one catalogue of the paper's variants (params, benches, docs use
it); the specs spell the same diffs in YAML. This test keeps the two from drifting apart.
"""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml

from ablate.spec.loading import load_spec
from core_policy.variants import GUIDANCE_VARIANTS, INJECTION_VARIANTS, OFFSET_SETS

pytestmark = pytest.mark.fast

SPECS = Path(__file__).resolve().parents[3] / "specs"

# Study-level controls that are not paper variants (so not in the catalogue): dp3 at the
# widths that give it ours's parameter count on the mixed base (specs/ablations.yaml).
CONTROLS = {"dp3_matched": {"trend": {"enabled": False}, "unet": {"down_dims": [40, 80, 160]}}}


def _policy_diffs(name: str) -> dict[str, dict]:
    raw = yaml.safe_load((SPECS / name).read_text())
    return {v["name"]: v.get("diff", {}).get("policy", {}) for v in raw["variants"]}


def test_guidance_spec_matches_the_catalogue() -> None:
    assert _policy_diffs("guidance.yaml") == GUIDANCE_VARIANTS


def test_injection_spec_matches_the_catalogue() -> None:
    diffs = _policy_diffs("injection.yaml")
    assert diffs.pop("dp3") == GUIDANCE_VARIANTS["dp3"]
    assert diffs == INJECTION_VARIANTS


def test_offsets_spec_matches_the_catalogue() -> None:
    diffs = _policy_diffs("offsets.yaml")
    assert diffs.pop("dp3") == GUIDANCE_VARIANTS["dp3"]
    assert {name: d["trend"]["offsets"] for name, d in diffs.items()} == OFFSET_SETS


@pytest.mark.parametrize("path", sorted(p.name for p in SPECS.glob("*.yaml")))
def test_every_shipped_spec_loads(path: str) -> None:
    spec = load_spec(SPECS / path)
    assert spec.variants and spec.baseline


ABLATIONS = ("main.yaml", "guidance.yaml", "offsets.yaml", "injection.yaml", "tune_trend.yaml")


def test_ablation_studies_run_on_the_probed_suite_not_on_easy_tasks() -> None:
    """main, guidance, offsets, injection and tune_trend use tasks of the discriminating suite
    (the base's task list), never MetaWorld's easy tasks, where dp3 saturates."""
    from core_policy.envs.metaworld_tasks import DIFFICULTY, GOAL_NOT_IN_CLOUD

    suite = set(load_spec(SPECS / "main.yaml").tasks) | set(
        yaml.safe_load((SPECS / "base" / "metaworld_cpu.yaml").read_text())["tasks"]
    )
    assert all(DIFFICULTY[t] != "easy" and t not in GOAL_NOT_IN_CLOUD for t in suite)
    for name in ABLATIONS:
        spec = load_spec(SPECS / name)
        assert set(spec.tasks) <= suite, name
    assert len(load_spec(SPECS / "main.yaml").tasks) >= 4


def test_mixed_specs_use_stride_four_anchors_and_real_future_targets(tmp_path: Path) -> None:
    """The paper's stride-4 anchors in mixed training; the default offsets are < 25% clipped and
    the long set {20,30,40,50} < 50% on the suite (expert-length table, no demos generated)."""
    from ablate.design.clipping import clipped_fractions
    from ablate.spec.loading import resolve_variants

    for name in ("guidance.yaml", "offsets.yaml", "injection.yaml"):
        spec = load_spec(SPECS / name)
        assert spec.training == "mixed" and spec.train.anchor_stride == 4, name
    offsets = load_spec(SPECS / "offsets.yaml")
    clipping = clipped_fractions(offsets, resolve_variants(offsets), tmp_path)
    assert clipping["default"].fraction is not None and clipping["default"].fraction < 0.25
    assert clipping["long"].fraction is not None and clipping["long"].fraction < 0.5


def test_act_spec_matches_the_catalogue() -> None:
    """specs/act.yaml's resolved ACT variants are core_policy's act / act_trend at ACT_CPU."""
    from core_policy.variants import ACT_CPU, ARCHITECTURE_VARIANTS, deep_merge

    spec = load_spec(SPECS / "act.yaml")
    assert (spec.baseline, spec.method) == ("act", "act_trend")
    raw = yaml.safe_load((SPECS / "act.yaml").read_text())
    shared = raw["policy"]
    assert shared["act"] == ACT_CPU
    for name, diff in _policy_diffs("act.yaml").items():
        spelled = deep_merge({"backbone": shared["backbone"]}, diff)
        assert spelled == ARCHITECTURE_VARIANTS[name]


def test_ablations_spec_plans_every_run_of_the_three_axis_studies(tmp_path: Path) -> None:
    """specs/ablations.yaml holds every variant of guidance, offsets and injection under the same
    run keys (so each of those studies is then answered from the cache), with 16 distinct
    configs and each config under one name only."""
    import json

    from typer.testing import CliRunner

    from ablate.cli import app

    params: dict[str, int] = {}

    def keys(name: str) -> dict[str, set[str]]:
        out = CliRunner().invoke(
            app, ["plan", str(SPECS / name), "--json", "--workdir", str(tmp_path / "wd")]
        )
        assert out.exit_code == 0, out.output
        by_variant: dict[str, set[str]] = {}
        for row in json.loads(out.stdout):
            by_variant.setdefault(row["variant"], set()).add(row["run_key"])
            params[row["variant"]] = row["params"]
        return by_variant

    combined = keys("ablations.yaml")
    planned = set().union(*combined.values())
    for name in ("guidance.yaml", "offsets.yaml", "injection.yaml", "seed_blocks.yaml"):
        for variant, wanted in keys(name).items():
            assert wanted <= planned, f"{name}: {variant} is not planned by ablations.yaml"
    spec = load_spec(SPECS / "ablations.yaml")
    assert (spec.baseline, spec.method, spec.seeds) == ("dp3", "ours", (0, 1, 2))
    assert len(combined) == 16 and len(planned) == 16 * 3  # no config under two names
    assert spec.eval.episodes * len(spec.eval.seeds) == 20 and spec.eval.checkpoint == "last"
    diffs = _policy_diffs("ablations.yaml")  # the catalogue's own diffs, nothing else
    offsets = {n: {"trend": {"offsets": o}} for n, o in OFFSET_SETS.items() if n != "default"}
    injection = {n: d for n, d in INJECTION_VARIANTS.items() if n != "bottleneck"}
    assert diffs == {**GUIDANCE_VARIANTS, **CONTROLS, **offsets, **injection}
    assert abs(params["dp3_matched"] / params["ours"] - 1) <= 0.02  # capacity within 2% of ours
    axes = {v.name: v.axis for v in spec.variants}
    assert {axes[n] for n in [*GUIDANCE_VARIANTS, *CONTROLS]} == {"guidance"}
    assert {axes[n] for n in INJECTION_VARIANTS if n != "bottleneck"} == {"injection"}
    assert {axes[n] for n in OFFSET_SETS if n != "default"} == {"offsets"}
