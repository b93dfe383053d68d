"""Importing the CLI (every command registered) loads no heavy library: `ablate --help` and a
bad argument answer at once (tests/ablate/test_import_direction.py checks the modules' own
top-level imports)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[3]
HEAVY = ("mlflow", "ray", "torch")

pytestmark = pytest.mark.subprocess


def test_importing_the_cli_loads_no_heavy_library() -> None:
    code = f"import sys, ablate.cli; print(sorted(m for m in {HEAVY!r} if m in sys.modules))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "[]"
