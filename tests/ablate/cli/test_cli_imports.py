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


def test_an_unknown_study_is_refused_without_importing_mlflow(tmp_path: Path) -> None:
    """report, status and plan of a name the store does not hold answer from the sqlite file
    alone (ablate.tracking.sqlite_peek), listing the studies that exist, as MLflow lists them."""
    from ablate.tracking.results import list_studies
    from ablate.tracking.sqlite_peek import study_names
    from tests.ablate._study_store import StudyWriter, store_uri

    uri = store_uri(tmp_path)
    StudyWriter(uri, tmp_path, "alpha").run("dp3", "guidance", "t1", 0, {"t1": {1: 0.5}})
    assert study_names(uri) == list_studies(uri) == ["alpha"]
    for command in ("report", "status", "plan"):
        code = (
            "import sys; from typer.testing import CliRunner; from ablate.cli import app; "
            f"r = CliRunner().invoke(app, [{command!r}, 'nope', '--workdir', {str(tmp_path)!r}]); "
            "print(r.exit_code, 'mlflow' in sys.modules); print(r.output)"
        )
        out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT)
        first, _, text = out.stdout.partition("\n")
        assert first == "2 False", out.stdout + out.stderr
        assert "'nope'" in text and "alpha" in text
