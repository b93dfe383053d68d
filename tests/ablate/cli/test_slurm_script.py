"""`ablate slurm --dry-run`: the batch script for 4 nodes x 1 GPU, written but never submitted
(the real submissions: tests/ablate/execution/test_slurm.py)."""

from __future__ import annotations

from pathlib import Path

import pytest
from typer.testing import CliRunner

from ablate.cli import app
from tests.ablate.conftest import tiny_study

pytestmark = pytest.mark.fast


@pytest.fixture
def spec_path(write_yaml) -> str:
    return str(write_yaml("slurm.yaml", tiny_study(name="slurm-tiny", seeds=[0])))


@pytest.mark.fast
def test_dry_run_for_four_nodes_with_a_gpu_each(spec_path: str, tmp_path: Path) -> None:
    result = CliRunner().invoke(app, [
        "slurm", spec_path, "--nodes", "4", "--gpus-per-node", "1", "--cpus-per-node",
        "8", "--time", "12:00:00", "--partition", "gpu", "--account", "lab",
        "--sbatch-arg=--qos=high", "--storage", str(tmp_path / "shared"), "--dry-run",
        "--workdir", str(tmp_path / "wd"),
    ])  # fmt: skip
    assert result.exit_code == 0, result.output
    script = result.output
    for line in ("#SBATCH --nodes=4", "#SBATCH --gpus-per-node=1", "#SBATCH --cpus-per-task=8",
                 "#SBATCH --time=12:00:00", "#SBATCH --partition=gpu", "#SBATCH --account=lab",
                 "#SBATCH --qos=high", "#SBATCH --signal=B:TERM@120"):  # fmt: skip
        assert line in script
    assert script.count("ray.scripts.scripts start") == 2  # the head, and one per other node
    assert "--num-gpus=1" in script and 'for node in "${nodes[@]:1}"' in script
    assert f"--storage {tmp_path / 'shared'}" in script and '--address "$head_ip:$port"' in script
    assert not (tmp_path / "wd" / "slurm").exists()  # nothing written, nothing submitted


@pytest.mark.fast
def test_several_nodes_without_shared_storage_are_refused(spec_path: str, tmp_path: Path) -> None:
    args = ["slurm", spec_path, "--nodes", "2", "--dry-run", "--workdir", str(tmp_path)]
    result = CliRunner().invoke(app, args)
    assert result.exit_code == 2 and "need --storage" in result.output
