"""bench/gpu_check.py cannot rot: its CPU path (``--device cpu --tiny``) runs every section.

The script is what a GPU session runs once, unattended, in a few minutes of borrowed device
time; this test runs exactly ``python bench/gpu_check.py --device cpu --tiny`` (tiny configs,
every section: the policy's steps and predictions, the DP3 reference when its imports are
there, the data path, a SIGKILLed-and-resumed run, and a real ``ablate run`` of a tiny MetaWorld
study) and checks the one JSON file it writes. Figures are not asserted (no wall-clock
assertions); the resume must be exact on CPU.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = [pytest.mark.subprocess, pytest.mark.ray, pytest.mark.sim]

ROOT = Path(__file__).resolve().parents[2]


def test_gpu_check_cpu_tiny_runs_every_section(tmp_path: Path) -> None:
    out = tmp_path / "out"
    env = {**os.environ, "OUT": str(out), "RAY_USAGE_STATS_ENABLED": "0"}
    proc = subprocess.run(
        [sys.executable, "bench/gpu_check.py", "--device", "cpu", "--tiny", "--threads", "1"],
        cwd=ROOT, env=env, capture_output=True, text=True, timeout=600, check=False,
    )  # fmt: skip
    report = json.loads((out / "gpu_check.json").read_text())  # under $OUT, as on a GPU
    failed = {name: report["sections"][name] for name in report["failed"]}
    assert proc.returncode == 0, (failed, proc.stderr[-3000:])
    assert report["failed"] == [] and report["device"] == "cpu" and report["tiny"]
    sections = report["sections"]
    assert set(sections) == {"policy", "peer", "data", "resume", "quickstart"}
    assert not any("error" in s for s in sections.values())

    policy = sections["policy"]
    for variant in ("dp3", "ours"):
        row = policy[variant]
        assert row["train_step_ms_fp32"] > 0 and row["train_step_ms_bf16"] > 0
        assert row["predict_ms"] > 0 and row["memory_mib_fp32"] is None  # no device memory
        assert row["fast_cpu_kernels_taken"]  # on CPU; on CUDA the check expects False
    assert policy["ours"]["params"] > policy["dp3"]["params"]
    assert set(policy["mtg_overhead_pct"]) == {
        "predict_ms",
        "train_step_ms_fp32",
        "train_step_ms_bf16",
    }

    peer = sections["peer"]  # measured where the reference's imports are installed
    if "skipped" in peer:
        # the reference's own imports are missing, or no ../shared/peer beside this checkout
        assert any(
            why in peer["skipped"] for why in ("einops, termcolor and omegaconf", "not found")
        )
    else:
        assert set(peer["rows"]) == {"dp3-reference", "project:dp3", "project:ours"}

    data = sections["data"]
    assert set(data["loop_samples_per_s"]) == {"plain", "thread", "workers"}
    assert data["config"]["point_cloud_memory_mapped"] and data["step_samples_per_s"] > 0

    resume = sections["resume"]
    assert resume["child_exit"] == -9 and resume["resumed_from_epoch"] == 1
    assert resume["exact"] and resume["loss_equal"]

    quick = sections["quickstart"]
    assert quick["ok"] and quick["cpu"]["rc"] == 0 and quick["cpu"]["wall_s"] > 0
    assert "gpus_1" not in quick and any("gpus_1" in s for s in report["skipped"])
