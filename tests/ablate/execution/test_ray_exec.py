"""ray_exec: a quiet local Ray (the terminal shows ablate's lines, not Ray's)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[3]


def test_first_ray_start_on_a_machine_prints_nothing_of_ray(tmp_path: Path) -> None:
    """A fresh HOME has no ~/.ray/auth_token: Ray's C++ core generates one and announces it on
    fd 2 before any log level applies. ablate filters that line and keeps every other one."""
    code = (
        "import sys; from ablate.execution.ray_exec import init_ray; import ray\n"
        "init_ray(None); ray.shutdown(); print('done')\n"
    )
    env = {**os.environ, "HOME": str(tmp_path), "RAY_USAGE_STATS_ENABLED": "0"}
    out = subprocess.run(
        [sys.executable, "-c", code], cwd=ROOT, env=env, capture_output=True, text=True, timeout=120
    )
    assert out.returncode == 0, out.stderr
    assert (tmp_path / ".ray" / "auth_token").exists()  # the line would have been printed
    assert "authentication token" not in out.stderr + out.stdout
    assert out.stdout.strip() == "done"
