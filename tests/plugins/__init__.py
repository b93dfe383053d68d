"""Benchmark plugins installed for real (pip --target) by the tests that need one.

Installing from a copy keeps setuptools' build/ and *.egg-info out of the checkout; no build
isolation and no index, so it works offline with the setuptools the environment already has.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
POINT_REACH = Path(__file__).resolve().parent / "point_reach"


def write_plugin(where: Path, dist: str, entry_points: dict[str, str], module: str) -> Path:
    """A one-module distribution `dist` (module named after it) declaring `entry_points`."""
    src = where / dist
    src.mkdir(parents=True)
    name = dist.replace("-", "_")
    eps = "\n".join(f'{k} = "{v}"' for k, v in entry_points.items())
    (src / "pyproject.toml").write_text(
        textwrap.dedent(f"""\
            [build-system]
            requires = ["setuptools>=68"]
            build-backend = "setuptools.build_meta"
            [project]
            name = "{dist}"
            version = "0.0.1"
            [tool.setuptools]
            py-modules = ["{name}"]
            [project.entry-points."ablate.benchmarks"]
            """)
        + eps
        + "\n"
    )
    (src / f"{name}.py").write_text(textwrap.dedent(module))
    return src


def install(site: Path, *sources: Path) -> Path:
    """pip install each source directory (a copy of it) into `site`; returns `site`."""
    copies = []
    for src in sources:
        copy = site.parent / f"src-{site.name}" / src.name
        shutil.copytree(src, copy, ignore=shutil.ignore_patterns("build", "*.egg-info"))
        copies.append(str(copy))
    cmd = [sys.executable, "-m", "pip", "install", "--quiet", "--no-deps"]
    cmd += ["--no-build-isolation", "--no-index", "--disable-pip-version-check"]
    out = subprocess.run([*cmd, "--target", str(site), *copies], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    return site


def env_with(*sites: Path) -> dict[str, str]:
    """The environment of a process that sees these sites and this checkout (and so do its
    local Ray workers, which inherit PYTHONPATH)."""
    path = os.pathsep.join([*map(str, sites), str(ROOT)])
    return {**os.environ, "PYTHONPATH": path, "RAY_USAGE_STATS_ENABLED": "0"}
