"""Import another checkout's ``core_policy`` next to this one's, for before/after benches."""

from __future__ import annotations

import importlib
import subprocess
import sys
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from types import ModuleType


def _ours() -> dict[str, ModuleType]:
    return {
        k: v for k, v in sys.modules.items() if k == "core_policy" or k.startswith("core_policy.")
    }


def load_core_policy(root: Path, names: tuple[str, ...]) -> dict[str, ModuleType]:
    """Import ``core_policy.<name>`` for each name from the checkout at ``root`` and detach those
    modules from sys.modules again, so that another checkout's ``core_policy`` (this one's) can
    be imported next in the same process; the returned modules keep working."""
    saved = _ours()
    for k in saved:
        del sys.modules[k]
    sys.path.insert(0, str(root))
    try:
        return {n: importlib.import_module(f"core_policy.{n}") for n in names}
    finally:
        sys.path.remove(str(root))
        for k in _ours():
            del sys.modules[k]
        sys.modules.update(saved)


@contextmanager
def worktree(repo: Path, ref: str) -> Iterator[Path]:
    """Commit `ref` of `repo` checked out in a temporary git worktree, removed afterwards."""
    tree = Path(tempfile.mkdtemp(prefix="ablate-before-")) / "tree"
    subprocess.run(
        ["git", "-C", str(repo), "worktree", "add", "--detach", str(tree), ref],
        check=True, capture_output=True,
    )  # fmt: skip
    try:
        yield tree
    finally:
        subprocess.run(["git", "-C", str(repo), "worktree", "remove", "--force", str(tree)])
