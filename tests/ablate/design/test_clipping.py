"""`ablate plan --design` reports the clipped-future-target fraction per variant, without demos."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from typer.testing import CliRunner

from ablate.cli import app
from core_policy.data import clipped_fraction
from core_policy.envs import get_benchmark
from tests.ablate.conftest import fake_study
from tests.tiny import PLANNING_POLICY

runner = CliRunner()

METAWORLD = {
    "name": "clip",
    "benchmark": {"name": "metaworld", "options": {"post_success_steps": 10}},
    "tasks": ["drawer-open-v3", "handle-press-v3"],
    "seeds": [0],
    "data": {"demos": 10, "seed": 0},
    # Clipping depends on the horizon, offsets and stride only; a small UNet and batch keep the
    # cost estimate's one-time calibration (--design times a training step per shape) short.
    "policy": PLANNING_POLICY,
    "train": {"batch_size": 8},
    "variants": [
        {"name": "dp3", "axis": "offsets", "diff": {"policy": {"trend": {"enabled": False}}}},
        {"name": "ours", "axis": "offsets"},
        {"name": "long", "axis": "offsets",
         "diff": {"policy": {"trend": {"offsets": [20, 30, 40, 50]}}}},
    ],
}  # fmt: skip


def _design(spec: Path, wd: Path) -> dict:
    result = runner.invoke(app, ["plan", str(spec), "--design", "--json", "--workdir", str(wd)])
    assert result.exit_code == 0, result.output
    return {v["variant"]: v for v in json.loads(result.stdout)["variants"]}


@pytest.mark.sim  # --design calibrates throughput on a fresh cache: builds envs (and
@pytest.mark.subprocess  # MetaWorld's first import in a process runs glfw's probe)
def test_clipped_fraction_per_variant_from_the_length_table(write_yaml, tmp_path: Path) -> None:
    variants = _design(write_yaml("clip.yaml", METAWORLD), tmp_path / "wd")
    assert set(variants) == {"dp3", "ours", "long"}
    for v in variants.values():
        assert 0.0 <= v["clipped_fraction"] <= 1.0
        assert v["episode_lengths_from"].startswith("expert-length table")
    assert variants["long"]["clipped_fraction"] > 2 * variants["ours"]["clipped_fraction"]
    assert variants["dp3"]["future_supervised"] is False and variants["ours"]["future_supervised"]
    assert not (tmp_path / "wd" / "data").exists() or not any((tmp_path / "wd" / "data").iterdir())
    # Longer post-success recording turns clipped targets into real future frames.
    longer = {
        **METAWORLD,
        "benchmark": {"name": "metaworld", "options": {"post_success_steps": 60}},
    }
    after = _design(write_yaml("longer.yaml", longer), tmp_path / "wd")
    assert after["long"]["clipped_fraction"] < variants["long"]["clipped_fraction"]
    # Anchor stride changes which windows exist, so the fraction is computed with it.
    strided = _design(
        write_yaml("s.yaml", {**METAWORLD, "train": {"batch_size": 8, "anchor_stride": 4}}),
        tmp_path,
    )
    bench = get_benchmark("metaworld", post_success_steps=10)
    lengths = [
        n for t in METAWORLD["tasks"] for n in bench.episode_lengths([t], 10, 0, tmp_path)[0]
    ]
    expected = clipped_fraction(lengths, 3, 8, 6, [5, 10, 15, 20], anchor_stride=4)
    assert strided["ours"]["clipped_fraction"] == pytest.approx(expected, abs=1e-4)


@pytest.mark.sim  # --design calibrates throughput on a fresh cache: builds envs (and
@pytest.mark.subprocess  # MetaWorld's first import in a process runs glfw's probe)
def test_text_design_names_the_fraction_and_unknown_lengths(
    write_yaml, tmp_path: Path, fake_benchmark: None
) -> None:
    text = runner.invoke(
        app, ["plan", str(write_yaml("c.yaml", METAWORLD)), "--design", "--workdir", str(tmp_path)]
    ).output
    assert "clipped future targets of long (offsets [20, 30, 40, 50]):" in text
    assert "unused: no future loss" in text  # dp3 has no future head
    fake = runner.invoke(
        app, ["plan", str(write_yaml("f.yaml", fake_study(name="fake"))), "--design", "--json",
              "--workdir", str(tmp_path)],
    )  # fmt: skip
    assert fake.exit_code == 0, fake.output
    assert all(v["clipped_fraction"] is None for v in json.loads(fake.stdout)["variants"])
