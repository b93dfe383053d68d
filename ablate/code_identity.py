"""What code a run was trained with: the code version, the numerics digest, the environment.

A run key names the code that made its numbers through ``CODE_VERSION``, bumped by hand. A
manual bump is easy to forget ("same maths, new rounding" is still new numbers), so a digest
of every source that defines training, sampling or evaluation numerics is *recorded* beside it
(``NUMERICS_DIGEST``), and a test fails when the sources no longer match the recorded digest.
Whoever edits those sources then decides, in the commit that updates the digest: bump
``CODE_VERSION`` when a number can change, or say why none can.

The digest reads each module's syntax tree without docstrings, so comments, docstrings and
formatting do not trip it; any change to code does. It is not part of the run key (a comment
fix must not orphan finished runs): the run key holds ``CODE_VERSION``, and every run records
the digest, git commit and library versions it actually ran with as MLflow tags.

A leaf module: it imports nothing of ablate.
"""

from __future__ import annotations

import ast
import hashlib
import importlib.metadata
import os
import subprocess
from functools import lru_cache
from pathlib import Path

import core_policy

# Bump by hand whenever training, sampling or evaluation numbers can change, so old results are
# not reused (the numerics digest below is the tripwire that makes forgetting it fail a test).
# Now: common random numbers within a seed (core_policy.streams). Why each earlier version was
# bumped is in the history of this line (`git log -L '/^CODE_VERSION/,+1:ablate/code_identity.py'`).
CODE_VERSION = "2026.12-6"

# Digest of the numerics sources (``numerics_digest()``) when they were last reviewed against
# CODE_VERSION. Last review: the image observation (variant dp) adds modules and late config
# fields, and test-only helpers left core_policy; no existing number moves
# (tests/core_policy/test_pins.py, every shipped run key).
NUMERICS_DIGEST = "1e147abf4788cfc7"

# Every module of core_policy defines numerics: the policy, its backbones (unet.py, act.py),
# kernels, the data path, the normalizer, training, evaluation and the benchmarks (envs/).
NUMERICS_PACKAGE = Path(core_policy.__file__).resolve().parent

# Libraries whose versions can move a number; recorded on every run.
LIBRARIES = ("torch", "numpy", "mujoco", "metaworld", "diffusers")


def numerics_sources() -> list[Path]:
    """The source files the digest covers, in a stable order."""
    return sorted(NUMERICS_PACKAGE.rglob("*.py"))


def _code_only(source: str) -> str:
    """The module's syntax tree without docstrings (comments and layout are not in it)."""
    tree = ast.parse(source)
    for node in ast.walk(tree):
        body = getattr(node, "body", None)
        if (
            isinstance(body, list)
            and body
            and isinstance(body[0], ast.Expr)
            and isinstance(body[0].value, ast.Constant)
            and isinstance(body[0].value.value, str)
        ):
            node.body = body[1:] or [ast.Pass()]
    return ast.dump(tree, include_attributes=False)


@lru_cache(maxsize=1)
def numerics_digest() -> str:
    """sha256 (16 hex) over the code of every numerics source, with its path."""
    h = hashlib.sha256()
    for path in numerics_sources():
        rel = path.relative_to(NUMERICS_PACKAGE).as_posix()
        h.update(rel.encode() + b"\0" + _code_only(path.read_text(encoding="utf-8")).encode())
        h.update(b"\0")
    return h.hexdigest()[:16]


def _git(*args: str) -> str | None:
    try:
        out = subprocess.run(
            ["git", *args],
            cwd=NUMERICS_PACKAGE,
            capture_output=True,
            text=True,
            timeout=10,
            check=True,
        )
    except (OSError, subprocess.SubprocessError):
        return None
    return out.stdout.strip()


def git_state() -> tuple[str | None, bool | None]:
    """(commit, dirty) of the checkout the code runs from; (None, None) outside a git tree.

    Dirty means a tracked file differs from the commit; published reports under reports/
    are written by `ablate report` itself and do not count.
    """
    commit = _git("rev-parse", "HEAD")
    if commit is None:
        return None, None
    status = _git(
        "status", "--porcelain", "--untracked-files=no", "--", ":(top)", ":(top,exclude)reports"
    )
    return commit, None if status is None else bool(status)


def library_versions() -> dict[str, str | None]:
    out: dict[str, str | None] = {}
    for package in LIBRARIES:
        try:
            out[package] = importlib.metadata.version(package)
        except importlib.metadata.PackageNotFoundError:
            out[package] = None
    return out


@lru_cache(maxsize=1)
def run_environment() -> dict[str, str]:
    """What a worker trains with, as flat strings (MLflow tags): code version, numerics digest,
    git commit and dirty flag, library versions. Computed once per process: the code a process
    imported is what it runs, whatever the checkout becomes later."""
    commit, dirty = git_state()
    env = {
        "code_version": CODE_VERSION,
        "numerics_digest": numerics_digest(),
        "git_commit": commit or "unknown",
        "git_dirty": "unknown" if dirty is None else str(dirty).lower(),
        # The plain-torch switch rounds differently (core_policy.kernels); the config field is
        # in the run key, the environment variable only here.
        "fast_kernels_env": os.environ.get("CORE_POLICY_FAST_KERNELS", "unset"),
    }
    env |= {name: version or "absent" for name, version in library_versions().items()}
    return env
