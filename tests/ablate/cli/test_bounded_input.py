"""Bounded input (issue 23, item 5), through the real CLI in process.

Hostile or broken specs and --set values (an alias bomb, 3000-deep nesting, a 5000-digit
integer, binary and UTF-16 files, extends chains that fan out or leave the spec's folder) end
in exit code 2 and one line naming the file, the key and the bound, never in a traceback or a
command that does not answer; --set addresses list items (variants[1].diff...) or refuses the
key; every problem of a spec is reported in one pass; a design that would record absurdly many
episodes is a spec error naming the keys that multiply. bench/bad_input.py times these inputs.
"""

from __future__ import annotations

import copy
import json
import random
from pathlib import Path
from typing import Any

import pytest
import yaml
from typer.testing import CliRunner

import ablate.tracking.tracker  # noqa: F401  (MLflow's first import runs `uname -p`: at collection)
from ablate.cli import app
from ablate.spec.reading import MAX_DEPTH, MAX_NODES, MAX_SPEC_BYTES, MAX_SPEC_FILES
from tests.ablate.cli.test_bad_input import FAKE

pytestmark = pytest.mark.fast

runner = CliRunner()
SHIPPED = Path(__file__).resolve().parents[3] / "specs"


def alias_bomb(levels: int = 9, width: int = 9) -> str:
    """The billion laughs: each level is ``width`` aliases of the one below (9**9 values)."""
    lines = ["l0: &l0 [" + ", ".join(["lol"] * width) + "]"]
    lines += [
        f"l{i}: &l{i} [" + ", ".join([f"*l{i - 1}"] * width) + "]" for i in range(1, levels + 1)
    ]
    return "\n".join([*lines, "name: bomb"]) + "\n"


def spec_text(**changes: Any) -> str:
    return yaml.safe_dump({**copy.deepcopy(FAKE), **changes}, sort_keys=False)


def _write(root: Path, files: dict[str, str | bytes]) -> None:
    for name, content in files.items():
        path = root / name
        path.parent.mkdir(parents=True, exist_ok=True)
        if isinstance(content, bytes):
            path.write_bytes(content)
        else:
            path.write_text(content)


def _plan(tmp_path: Path, spec: str, *more: str):
    return runner.invoke(app, ["plan", spec, "--workdir", str(tmp_path / "wd"), *more])


def _one_line_error(result) -> str:
    """The command's whole answer: exit 2 and one `error:` line on stderr, no traceback."""
    text = result.output + (result.stderr or "")
    assert result.exit_code == 2, text
    assert isinstance(result.exception, SystemExit), repr(result.exception)
    assert "Traceback" not in text
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: invalid study spec: "), lines
    return lines[0]


BAD_FILES: list[tuple[str, str | bytes, list[str]]] = [
    ("alias bomb", alias_bomb(), ["bad.yaml: <root>", f"more than {MAX_NODES} values", "line "]),
    (
        "3000-deep flow nesting",
        "name: deep\npolicy: " + "[" * 3000 + "]" * 3000 + "\n",
        ["bad.yaml: <root>", f"nested deeper than {MAX_DEPTH} levels", "line 2"],
    ),
    (
        "3000-deep block nesting",
        "name: deep\npolicy:\n" + "- " * 3000 + "x\n",
        ["bad.yaml: <root>", f"nested deeper than {MAX_DEPTH} levels"],
    ),
    (
        "an alias deepens past the bound",
        "a: &a " + "[" * 40 + "]" * 40 + "\nb: " + "[" * 40 + "*a" + "]" * 40 + "\n",
        ["bad.yaml: <root>", f"nested deeper than {MAX_DEPTH} levels", "alias *a"],
    ),
    (
        "5000-digit integer",
        "name: big\ntrain: {epochs: " + "9" * 5000 + "}\n",
        ["bad.yaml: <root>", "integer of 5000 characters at line 2", "at most 100"],
    ),
    (
        "binary file",
        random.Random(0).randbytes(4096),
        ["bad.yaml: <root>", "binary file"],
    ),
    (
        "UTF-16 with a byte-order mark",
        spec_text().encode("utf-16"),
        ["bad.yaml: <root>", "UTF-16", "save the spec as UTF-8"],
    ),
    (
        "UTF-16 without a byte-order mark",
        spec_text().encode("utf-16-le"),
        ["bad.yaml: <root>", "NUL byte at line 1", "UTF-16"],
    ),
    (
        "larger than the bound",
        "# " + "x" * MAX_SPEC_BYTES + "\n" + spec_text(),
        ["bad.yaml: <root>", f"larger than {MAX_SPEC_BYTES} bytes"],
    ),
    ("alias inside its own anchor", "a: &a [1, *a]\n", ["bad.yaml: <root>", "alias *a inside"]),
    ("a date that is none", "name: x\nwhen: 2024-13-45\n", ["invalid YAML value", "month"]),
]


@pytest.mark.parametrize(
    ("content", "expect"), [c[1:] for c in BAD_FILES], ids=[c[0] for c in BAD_FILES]
)
def test_a_bad_file_is_one_line_and_exit_2(tmp_path: Path, monkeypatch, content, expect) -> None:
    monkeypatch.chdir(tmp_path)
    _write(tmp_path, {"bad.yaml": content})
    line = _one_line_error(_plan(tmp_path, "bad.yaml"))
    for part in expect:
        assert part in line, line
    assert not (tmp_path / "wd").exists()


def test_a_device_is_no_spec(tmp_path: Path) -> None:
    line = _one_line_error(_plan(tmp_path, "/dev/zero"))
    assert "/dev/zero: <root>: not a regular file" in line


BAD_SETS: list[tuple[str, str, list[str]]] = [
    ("alias bomb", "policy=" + alias_bomb().replace("\n", ", ").join("{}"), ["--set: policy"]),
    ("3000-deep value", "policy=" + "[" * 3000 + "]" * 3000, ["--set: policy", "deeper than 64"]),
    ("5000-digit value", "train.epochs=" + "9" * 5000, ["--set: train.epochs", "integer of 5000"]),
    ("not a key path", "variants[1.diff.x=1", ["--set: variants[1.diff.x", "not a key path"]),
    ("empty name", "train..epochs=1", ["--set: train..epochs", "not a key path"]),
    ("too deep a key", "a" + ".a" * MAX_DEPTH + "=1", ["--set: a.a.a", f"deeper than {MAX_DEPTH}"]),
    ("past a list", "variants[5].name=x", ["--set: variants[5]", "no such key"]),
    (
        "a variant's unknown key",
        "variants[1].diff.x=1",
        ["--set: variants[1].diff.x", "unknown key; expected one of: policy, train, data"],
    ),
    (
        "a variant's bad value",
        "variants[1].diff.train.epochs=-1",
        ["--set: variants[1].diff.train.epochs", "in variant 'ours'", "greater than"],
    ),
]


@pytest.mark.parametrize(
    ("override", "expect"), [c[1:] for c in BAD_SETS], ids=[c[0] for c in BAD_SETS]
)
def test_a_bad_set_is_one_line_and_exit_2(
    fake_benchmark, tmp_path: Path, monkeypatch, override, expect
) -> None:
    monkeypatch.chdir(tmp_path)
    _write(tmp_path, {"ok.yaml": spec_text()})
    line = _one_line_error(_plan(tmp_path, "ok.yaml", "--set", override))
    for part in expect:
        assert part in line, line


def _run_keys(result) -> dict[str, str]:
    assert result.exit_code == 0, result.output
    return {r["variant"]: r["run_key"] for r in json.loads(result.stdout)}


def test_set_addresses_a_variant_by_index(fake_benchmark, tmp_path: Path, monkeypatch) -> None:
    """variants[1].diff... changes the second variant (it used to create a key 'variants[1]')."""
    monkeypatch.chdir(tmp_path)
    _write(tmp_path, {"ok.yaml": spec_text()})
    before = _run_keys(_plan(tmp_path, "ok.yaml", "--json"))
    after = _run_keys(
        _plan(tmp_path, "ok.yaml", "--json", "--set", "variants[1].diff.train.lr=0.01")
    )
    dotted = _run_keys(
        _plan(tmp_path, "ok.yaml", "--json", "--set", "variants.1.diff.train.lr=0.01")
    )
    assert after["dp3"] == before["dp3"] and after["ours"] != before["ours"]
    assert dotted == after


def test_every_problem_is_reported_in_one_pass(fake_benchmark, tmp_path: Path, monkeypatch) -> None:
    """A typo in a variant's diff shows beside the study's own problems, not after they are
    fixed: with an unknown study key, an unknown benchmark, or a baseline that is no variant."""
    monkeypatch.chdir(tmp_path)
    diff = {"name": "ours", "diff": {"policy": {"trend": {"ofsets": [5]}}, "train": {"lrr": 1}}}
    variants = [FAKE["variants"][0], diff]
    typos = [
        "bad.yaml: variants[1].diff.policy.trend.ofsets",
        "bad.yaml: variants[1].diff.train.lrr",
    ]
    for change, study_problem in (
        ({"colour": "red"}, "bad.yaml: colour: unknown key"),
        ({"benchmark": {"name": "nope"}}, "bad.yaml: benchmark.name: unknown benchmark"),
        ({"baseline": "dp4"}, "bad.yaml: baseline: must be one of the variants"),
        ({"tasks": ["reach-v4"]}, "bad.yaml: tasks[0]: unknown task"),
    ):
        _write(tmp_path, {"bad.yaml": spec_text(variants=variants, **change)})
        result = _plan(tmp_path, "bad.yaml")
        assert result.exit_code == 2, result.output
        assert "invalid study spec (3 problems):" in result.stderr, result.stderr
        for part in (study_problem, *typos):
            assert part in result.stderr, result.stderr


def test_absurd_episode_volume_is_a_spec_error_naming_the_keys(
    fake_benchmark, tmp_path: Path, monkeypatch
) -> None:
    """Every factor within its own bound, their product not: 10000 episodes x 3 eval seeds x
    3 seeds x 1 task x 1000 evaluations x 2 variants."""
    monkeypatch.chdir(tmp_path)
    protocol = {"every_epochs": 1, "episodes": 10_000, "seeds": [0, 10_000, 20_000]}
    _write(
        tmp_path, {"bad.yaml": spec_text(eval=protocol, train={"epochs": 1000}, seeds=[0, 1, 2])}
    )
    line = _one_line_error(_plan(tmp_path, "bad.yaml"))
    for part in ("bad.yaml: eval.episodes", "180,000,000 evaluation episodes", "more than 10,000,000",
                 "eval.episodes (10000)", "eval.seeds (3)", "seeds (3)", "tasks (1)",
                 "evaluations (2000 over 2 variants", "train.epochs", "eval.every_epochs"):  # fmt: skip
        assert part in line, line


def test_extends_stays_in_the_specs_folder_unless_allowed(
    fake_benchmark, tmp_path: Path, monkeypatch
) -> None:
    monkeypatch.chdir(tmp_path)
    outside = tmp_path / "elsewhere" / "base.yaml"
    _write(tmp_path, {
        "elsewhere/base.yaml": spec_text(),
        "study/up.yaml": yaml.safe_dump({"extends": "../elsewhere/base.yaml"}),
        "study/absolute.yaml": yaml.safe_dump({"extends": str(outside)}),
        "study/inside.yaml": yaml.safe_dump({"extends": "sub/base.yaml"}),
        "study/sub/base.yaml": spec_text(),
    })  # fmt: skip
    (tmp_path / "study" / "link.yaml").symlink_to(outside)
    _write(tmp_path, {"study/via_link.yaml": yaml.safe_dump({"extends": "link.yaml"})})
    for spec in ("study/up.yaml", "study/absolute.yaml", "study/via_link.yaml"):
        line = _one_line_error(_plan(tmp_path, spec))
        assert f"{spec}: extends: outside study (the spec's folder)" in line, line
        assert "pass --allow-extends-outside" in line
        assert _plan(tmp_path, spec, "--allow-extends-outside").exit_code == 0
    assert _plan(tmp_path, "study/inside.yaml").exit_code == 0
    status = ["status", "study/up.yaml", "--workdir", str(tmp_path / "wd")]
    assert runner.invoke(app, status).exit_code == 2
    assert runner.invoke(app, [*status, "--allow-extends-outside"]).exit_code == 0


def test_any_spec_may_extend_the_shipped_specs(fake_benchmark, tmp_path: Path) -> None:
    child = {**copy.deepcopy(FAKE), "extends": str(SHIPPED / "base" / "metaworld_cpu.yaml")}
    child["eval"] = {**child["eval"], "checkpoint": "last"}
    _write(tmp_path, {"mine/child.yaml": yaml.safe_dump(child)})
    result = _plan(tmp_path, str(tmp_path / "mine" / "child.yaml"))
    assert result.exit_code == 0, result.output


def test_an_extends_fan_out_is_bounded(tmp_path: Path, monkeypatch) -> None:
    """Each file extends the next twice: 2**6 reads from six files, more than MAX_SPEC_FILES."""
    monkeypatch.chdir(tmp_path)
    files = {f"f{i}.yaml": yaml.safe_dump({"extends": [f"f{i + 1}.yaml"] * 2}) for i in range(6)}
    files["f6.yaml"] = spec_text()
    _write(tmp_path, files)
    line = _one_line_error(_plan(tmp_path, "f0.yaml"))
    assert f"extends reads more than {MAX_SPEC_FILES} files in all" in line, line


@pytest.fixture(scope="module")
def empty_store(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A work directory with an (empty) tracking store, for `ablate report`."""
    from mlflow.tracking import MlflowClient

    wd = tmp_path_factory.mktemp("store") / "wd"
    wd.mkdir()
    MlflowClient(f"sqlite:///{wd / 'mlflow.db'}").search_experiments()
    return wd


@pytest.mark.parametrize(
    ("content", "says"),
    [
        (alias_bomb(), f"more than {MAX_NODES} values"),
        ("name: deep\npolicy: " + "[" * 3000 + "]" * 3000 + "\n", "nested deeper than"),
        ("name: big\ntrain: {epochs: " + "9" * 5000 + "}\n", "integer of 5000 characters"),
    ],
    ids=["alias bomb", "3000-deep", "5000 digits"],
)
def test_report_reads_a_spec_within_the_bounds(
    empty_store: Path, tmp_path: Path, content: str, says: str
) -> None:
    """`ablate report SPEC` reads the spec's name before loading it: within the bounds too."""
    _write(tmp_path, {"bad.yaml": content})
    args = ["report", str(tmp_path / "bad.yaml"), "--workdir", str(empty_store)]
    result = runner.invoke(app, args)
    assert result.exit_code == 2, result.output
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and "bad.yaml: cannot read spec: YAML" in lines[0], lines
    assert says in lines[0] and "Traceback" not in result.output
