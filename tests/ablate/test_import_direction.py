"""Packages import one way: each of ablate's parts imports only what stands to its left.

    leaf modules (rules, records, workdir, storage, code_identity, tracking_server, redact,
    machine_cache)
      -> spec -> plan -> design -> tracking -> {execution, report} -> {tune, cli}

execution and report do not import each other, and core_policy imports nothing of ablate.
Imports inside functions count too (a lazy import is still a dependency).
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

pytestmark = pytest.mark.fast

ROOT = Path(__file__).resolve().parents[2]
LEAVES = {
    "rules",
    "vocab",
    "workdir",
    "storage",
    "code_identity",
    "tracking_server",
    "redact",
    "machine_cache",
}
RANK = {
    "spec": 1,
    "plan": 2,
    "design": 2.5,
    "tracking": 3,
    "execution": 4,
    "report": 4,
    "tune": 5,
    "cli": 5,
}


def _part(module: str) -> str | None:
    """'ablate.report.build' -> 'report'; 'ablate.vocab' -> 'vocab'; else None."""
    parts = module.split(".")
    return parts[1] if parts[0] == "ablate" and len(parts) > 1 else None


def _imports(path: Path) -> list[tuple[int, str]]:
    """(line, module) of every absolute import in the file, type-checking-only ones included."""
    out = []
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            out += [(node.lineno, a.name) for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names = [f"{node.module}.{a.name}" for a in node.names]
            out += [(node.lineno, n if node.module == "ablate" else node.module) for n in names]
    return sorted(set(out))


def _allowed(src: str, dst: str) -> bool:
    if src == dst or dst in LEAVES:
        return True
    if src in LEAVES:
        return False
    return RANK.get(dst, 99) < RANK.get(src, -1) or (src, dst) == ("cli", "tune")


def test_ablate_imports_one_way() -> None:
    bad = []
    for path in sorted((ROOT / "ablate").rglob("*.py")):
        rel = path.relative_to(ROOT / "ablate")
        src = rel.parts[0].removesuffix(".py")
        for line, module in _imports(path):
            dst = _part(module)
            if dst is not None and not _allowed(src, dst):
                bad.append(f"ablate/{rel.as_posix()}:{line}: {src} imports {module}")
    assert not bad, "upward or sideways imports:\n" + "\n".join(bad)


def _module_of(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def test_no_import_cycles_between_modules() -> None:
    """A module never reaches itself through its imports (report's build, captions and
    provenance used to import each other for type hints: the shared types live apart)."""
    modules = {_module_of(p): p for p in (ROOT / "ablate").rglob("*.py")}
    graph = {
        name: {m for _, imp in _imports(path) for m in modules if imp == m and m != name}
        for name, path in modules.items()
    }
    cycles = []
    state: dict[str, int] = {}  # 1: on the current path, 2: done

    def visit(node: str, path: list[str]) -> None:
        state[node] = 1
        for nxt in sorted(graph[node]):
            if state.get(nxt) == 1:
                cycles.append(" -> ".join([*path[path.index(nxt) :], nxt]))
            elif nxt not in state:
                visit(nxt, [*path, nxt])
        state[node] = 2

    for name in sorted(graph):
        if name not in state:
            visit(name, [name])
    assert not cycles, "import cycles:\n" + "\n".join(cycles)


def test_core_policy_imports_nothing_of_ablate() -> None:
    bad = [
        f"{path.relative_to(ROOT).as_posix()}:{line}: {module}"
        for path in sorted((ROOT / "core_policy").rglob("*.py"))
        for line, module in _imports(path)
        if module == "ablate" or module.startswith("ablate.")
    ]
    assert not bad, "\n".join(bad)


def test_the_rule_itself() -> None:
    assert _allowed("report", "tracking") and _allowed("plan", "spec")
    assert _allowed("cli", "tune") and _allowed("tune", "report")
    assert not _allowed("plan", "report") and not _allowed("spec", "report")
    assert not _allowed("report", "execution") and not _allowed("execution", "report")
    assert not _allowed("workdir", "tracking") and _allowed("report", "vocab")


def test_only_tracking_talks_to_mlflow() -> None:
    """MLflow behind one door: every other package reads and writes through tracking's
    interfaces (the reader, the Tracker, the run index), so a store change lands in one room."""
    bad = [
        f"{path.relative_to(ROOT).as_posix()}:{line}: {module}"
        for path in sorted((ROOT / "ablate").rglob("*.py"))
        if path.relative_to(ROOT / "ablate").parts[0] != "tracking"
        for line, module in _imports(path)
        if module == "mlflow" or module.startswith("mlflow.")
    ]
    assert not bad, "MLflow imported outside ablate/tracking/:\n" + "\n".join(bad)


HEAVY = ("mlflow", "ray", "torch")


def test_cli_modules_import_no_heavy_library_at_module_level() -> None:
    """`ablate --help` and a bad argument answer at once: a command imports MLflow, Ray or
    torch inside the function that needs them, never at the top of a cli module."""
    bad = []
    for path in sorted((ROOT / "ablate" / "cli").rglob("*.py")):
        for node in ast.parse(path.read_text(encoding="utf-8")).body:
            names = (
                [a.name for a in node.names] if isinstance(node, ast.Import)
                else [node.module] if isinstance(node, ast.ImportFrom) and node.module
                else []
            )  # fmt: skip
            bad += [f"{path.name}:{node.lineno}: {n}" for n in names if n.split(".")[0] in HEAVY]
    assert not bad, "\n".join(bad)
