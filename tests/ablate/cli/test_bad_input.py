"""A corpus of malformed specs and bad command lines, all through the real CLI in process.

Every case must end in exit code 2 with a message naming the file and key path (or the
argument) at fault, no traceback, nothing written (no work directory, no store, no report),
and an answer within seconds.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pytest
import yaml
from typer.testing import CliRunner

from ablate.cli import app
from core_policy.variants import deep_merge
from tests.tiny import PLANNING_POLICY

pytestmark = [pytest.mark.sim]

runner = CliRunner()

FAKE: dict[str, Any] = {
    "name": "bad",
    "benchmark": {"name": "fake"},
    "tasks": ["reach-v3"],
    "seeds": [0],
    "policy": {**PLANNING_POLICY, "trend": {"offsets": [2, 4]}},
    "train": {"epochs": 2},
    "eval": {"every_epochs": 1, "episodes": 2},
    "variants": [
        {"name": "dp3", "diff": {"policy": {"trend": {"enabled": False}}}},
        {"name": "ours"},
    ],
}
# A MetaWorld base like specs/base/metaworld_cpu.yaml, for children that extend it.
MW_BASE: dict[str, Any] = {
    "benchmark": {
        "name": "metaworld",
        "options": {"n_points": 64, "point_cloud": {"width": 48, "height": 48}},
    },
    "seeds": [0],
    "policy": {"unet": {"down_dims": [16, 32, 64], "n_groups": 4}},
    "train": {"epochs": 4},
    "eval": {"every_epochs": 2, "episodes": 2},
}
MW_CHILD: dict[str, Any] = {
    "extends": "base.yaml",
    "name": "child",
    "tasks": ["drawer-open-v3"],
    "variants": [{"name": "dp3"}, {"name": "ours"}],
}
GOOD_CSV = "category,task,dp3,ours\nA,t1,50,60\n"


def fake(**changes: Any) -> dict[str, Any]:
    """FAKE with ``changes`` deep-merged in (lists replaced); a value None deletes the key."""
    out = deep_merge(copy.deepcopy(FAKE), changes)
    return {k: v for k, v in out.items() if v is not None}


def child(**changes: Any) -> dict[str, Any]:
    return deep_merge(copy.deepcopy(MW_CHILD), changes)


@dataclass
class Case:
    id: str
    files: dict[str, Any]  # name -> dict (YAML), str (text) or bytes
    args: list[str]  # {wd} = the work directory, {tmp} = the test folder
    expect: list[str]  # substrings of the message: the file and key path first
    store: bool = False  # with an existing (empty) tracking store in {wd}
    extra: dict[str, Any] = field(default_factory=dict)


def plan(name: str = "bad.yaml", *more: str) -> list[str]:
    return ["plan", name, "--workdir", "{wd}", *more]


def spec_case(id: str, content: Any, path: str, *message: str, name: str = "bad.yaml") -> Case:
    return Case(id, {name: content}, plan(name), [f"{name}: {path}", *message])


CASES: list[Case] = [
    # ---------------------------------------------------------------- files
    Case("missing spec", {}, plan("nope.yaml"), ["nope.yaml", "No such file"]),
    Case("spec is a directory", {"d/x.yaml": FAKE}, plan("d"), ["d: <root>", "is a directory"]),
    spec_case("non-UTF-8 bytes", b"name: bad\n\xff\xfe: 1\n", "<root>", "not UTF-8", "line 2"),
    spec_case("invalid YAML", "name: [unclosed\n", "<root>", "invalid YAML at line"),
    spec_case("not a mapping", "- a\n- b\n", "<root>", "must be a mapping"),
    spec_case("duplicate key", "name: a\nname: b\n", "<root>", "duplicate key 'name'"),
    spec_case("empty file", "", "<root>", "the file is empty"),
    spec_case("only comments", "# a spec to come\n", "<root>", "the file is empty"),
    spec_case("extends a missing file", fake(extends="gone.yaml"), "extends", "no such file"),
    spec_case("extends is a number", fake(extends=3), "extends", "expected a path"),
    Case(
        "circular extends",
        {"a.yaml": {"extends": "b.yaml"}, "b.yaml": {"extends": "a.yaml"}},
        plan("a.yaml"),
        ["circular extends", "a.yaml -> b.yaml -> a.yaml"],
    ),
    Case(
        "extends a directory",
        {"sub/x.yaml": FAKE, "bad.yaml": fake(extends="sub")},
        plan(),
        ["bad.yaml: extends", "no such file"],
    ),
    # ---------------------------------------------------------------- keys and values
    spec_case("unknown top-level key", fake(colour="red"), "colour", "unknown key"),
    spec_case(
        "typo in a nested key",
        fake(policy={"trend": {"ofsets": [5]}}),
        "policy.trend.ofsets",
        "unknown key",
    ),
    spec_case(
        "removed train.val_fraction",
        fake(train={"val_fraction": 0.1}),
        "train.val_fraction",
        "unknown key",
    ),
    spec_case(
        "absurd epochs (used to hang)",
        fake(train={"epochs": 99999999999999999999999}),
        "train.epochs",
        "less than or equal to 100000",
        "(got 99999999999999999999999)",
    ),
    spec_case("negative epochs", fake(train={"epochs": -1}), "train.epochs", "greater than"),
    spec_case("epochs as text", fake(train={"epochs": "ten"}), "train.epochs", "valid integer"),
    spec_case("huge batch", fake(train={"batch_size": 10**7}), "train.batch_size", "less than"),
    spec_case("too many seeds", fake(seeds=list(range(101))), "seeds", "at most 100"),
    spec_case("negative seed", fake(seeds=[-1]), "seeds[0]", "greater than or equal to 0"),
    spec_case("huge episodes", fake(eval={"episodes": 10**9}), "eval.episodes", "less than"),
    spec_case("huge n_envs", fake(eval={"n_envs": 10**6}), "eval.n_envs", "less than"),
    spec_case("huge every_epochs", fake(eval={"every_epochs": 10**9}), "eval.every_epochs", "less"),
    spec_case("huge max_steps", fake(eval={"max_steps": 10**9}), "eval.max_steps", "less than"),
    spec_case("huge demos", fake(data={"demos": 10**9}), "data.demos", "less than"),
    spec_case("demo seed out of range", fake(data={"seed": 50_000}), "data.seed", "less than"),
    spec_case("huge points", fake(policy={"n_points": 10**9}), "policy.n_points", "less than"),
    spec_case(
        "huge width",
        fake(policy={"unet": {"down_dims": [16, 10**9]}}),
        "policy.unet.down_dims[1]",
        "less than",
    ),
    spec_case(
        "too many offsets",
        fake(policy={"trend": {"offsets": list(range(1, 100))}}),
        "policy.trend.offsets",
        "at most 64",
    ),
    spec_case("bad study name", fake(name=".."), "name", "invalid study name", "(got '..')"),
    spec_case(
        "bad variant name",
        fake(variants=[{"name": "a/b"}, {"name": "ours"}]),
        "variants[0].name",
        "invalid variant name",
    ),
    spec_case(
        "duplicate variant",
        fake(variants=[{"name": "ours"}, {"name": "ours"}], baseline="ours"),
        "variants[1].name",
        "duplicate variant name",
    ),
    spec_case("baseline not a variant", fake(baseline="dp4"), "baseline", "must be one of"),
    spec_case("unknown task", fake(tasks=["reach-v4"]), "tasks[0]", "did you mean reach-v3"),
    spec_case("unknown benchmark", fake(benchmark={"name": "nope"}), "benchmark.name", "unknown"),
    spec_case(
        "bad checkpoint rule",
        fake(eval={"checkpoint": "best:3"}),
        "eval.checkpoint",
        "(got 'best:3')",
    ),
    spec_case(
        "checkpoint epoch never evaluated",
        fake(eval={"checkpoint": "epoch:7"}),
        "eval.checkpoint",
        "not at 7",
    ),
    spec_case("train.seed set by hand", fake(train={"seed": 3}), "train.seed", "must not be set"),
    spec_case(
        "overlapping eval seed streams",
        fake(eval={"seeds": [0, 5], "episodes": 10}),
        "eval.seeds",
        "eval seeds 0 and 5 overlap",
    ),
    spec_case(
        "eval seeds replay demo seeds",
        fake(eval={"seeds": [1_000_000_005]}),
        "eval.seeds",
        "overlaps the demo seeds",
    ),
    spec_case(
        "variant diff breaks a model check",
        fake(
            variants=[
                {"name": "dp3"},
                {"name": "ours", "diff": {"policy": {"horizon": {"n_action": 7}}}},
            ]
        ),
        "variants[1].diff.policy.horizon.n_action",
        "in variant 'ours'",
        "(got 7)",
    ),
    spec_case(
        "absurd search trials",
        fake(
            search={
                "base_variant": "ours",
                "trials": 10**12,
                "space": {"policy.trend.lambda_future": {"type": "float", "low": 0.1, "high": 1}},
            }
        ),
        "search.trials",
        "less than or equal to 10000",
    ),
    # ---------------------------------------------------------------- a child over a base
    Case(
        "child empties down_dims",
        {"base.yaml": MW_BASE, "c.yaml": child(policy={"unet": {"down_dims": []}})},
        plan("c.yaml"),
        ["c.yaml: policy.unet.down_dims", "must not be empty", "(got [])"],
    ),
    Case(
        "child breaks the horizon",
        {"base.yaml": MW_BASE, "c.yaml": child(policy={"horizon": {"horizon": 6}})},
        plan("c.yaml"),
        ["c.yaml: policy.horizon.horizon", "divisible", "(got 6)"],
    ),
    Case(
        "child switches to zarr over MetaWorld options",
        {"base.yaml": MW_BASE, "c.yaml": child(benchmark={"name": "zarr"})},
        plan("c.yaml"),
        [
            "base.yaml: benchmark.options.n_points",
            "benchmark 'zarr' (named in c.yaml) takes no option 'n_points'",
            "base.yaml: benchmark.options.point_cloud",
        ],
    ),
    Case(
        "bad adapter option",
        {
            "base.yaml": MW_BASE,
            "c.yaml": child(benchmark={"options": {"point_cloud": {"width": 10**6}}}),
        },
        plan("c.yaml"),
        ["c.yaml: benchmark.options.point_cloud.width", "in benchmark 'metaworld'"],
    ),
    # ---------------------------------------------------------------- --set
    Case(
        "--set without =",
        {"bad.yaml": FAKE},
        plan("bad.yaml", "--set", "nonsense"),
        ["--set", "KEY.PATH=VALUE"],
    ),
    Case(
        "--set without key",
        {"bad.yaml": FAKE},
        plan("bad.yaml", "--set", "=3"),
        ["--set", "KEY.PATH=VALUE"],
    ),
    Case(
        "--set bad YAML",
        {"bad.yaml": FAKE},
        plan("bad.yaml", "--set", "seeds=[1"),
        ["--set: seeds", "not valid YAML"],
    ),
    Case(
        "--set past a list",
        {"bad.yaml": FAKE},
        plan("bad.yaml", "--set", "tasks.5=x"),
        ["--set: tasks[5]", "no such key"],
    ),
    Case(
        "--set below a number",
        {"bad.yaml": FAKE},
        plan("bad.yaml", "--set", "train.epochs.x=1"),
        ["--set: train.epochs.x", "no such key"],
    ),
    Case(
        "--set absurd value",
        {"bad.yaml": FAKE},
        plan("bad.yaml", "--set", "train.epochs=1e30"),
        ["--set: train.epochs"],
    ),
    Case(
        "--set a misspelt key",
        {"bad.yaml": FAKE},
        plan("bad.yaml", "--set", "trian.epochs=3"),
        ["--set: trian", "unknown key"],  # the typo is in --set, not in the file
    ),
    Case(
        "a base's baseline, a child's variants",
        {
            "base.yaml": fake(name=None, variants=None, baseline="dp3", method="ours"),
            "bad.yaml": {"extends": "base.yaml", "name": "c", "variants": [{"name": "a"}]},
        },
        plan("bad.yaml"),
        ["bad.yaml: variants", "baseline 'dp3' (set in", "add a variant named 'dp3'"],
    ),
    # ---------------------------------------------------------------- other commands
    Case(
        "status of a bad spec",
        {"bad.yaml": fake(train={"epochs": 0})},
        ["status", "bad.yaml", "--workdir", "{wd}"],
        ["bad.yaml: train.epochs"],
    ),
    Case(
        "run with a bad spec",
        {"bad.yaml": fake(train={"epochs": 0})},
        ["run", "bad.yaml", "--workdir", "{wd}", "--no-progress"],
        ["bad.yaml: train.epochs"],
    ),
    Case(
        "tune without search",
        {"bad.yaml": FAKE},
        ["tune", "bad.yaml", "--workdir", "{wd}"],
        ["'bad'", "no `search:` section"],
    ),
    Case(
        "workdir is a file",
        {"bad.yaml": FAKE, "wdfile": "x"},
        ["run", "bad.yaml", "--workdir", "wdfile", "--no-progress"],
        ["wdfile", "not a directory"],
    ),
    Case(
        "run --max-parallel 0",
        {"bad.yaml": FAKE},
        ["run", "bad.yaml", "--workdir", "{wd}", "--max-parallel", "0"],
        ["--max-parallel"],
    ),
    Case(
        "run --retries 10**6",
        {"bad.yaml": FAKE},
        ["run", "bad.yaml", "--workdir", "{wd}", "--retries", "1000000"],
        ["--retries"],
    ),
    Case(
        "tune --trials 0",
        {"bad.yaml": FAKE},
        ["tune", "bad.yaml", "--workdir", "{wd}", "--trials", "0"],
        ["--trials"],
    ),
    Case("ui --port 70000", {}, ["ui", "--workdir", "{wd}", "--port", "70000"], ["--port"]),
    Case("report without a store", {}, ["report", "x", "--workdir", "{wd}"], ["no tracking store"]),
    Case(
        "report unknown study",
        {},
        ["report", "ghost", "--workdir", "{wd}"],
        ["unknown study 'ghost'"],
        store=True,
    ),
    Case(
        "report study '..'",
        {},
        ["report", "..", "--workdir", "{wd}"],
        ["invalid study name", "'..'"],
        store=True,
    ),
    Case(
        "report bad --format",
        {},
        ["report", "x", "--workdir", "{wd}", "--format", "xls"],
        ["unknown format", "xls"],
        store=True,
    ),
    Case(
        "report bad --checkpoint",
        {},
        ["report", "x", "--workdir", "{wd}", "--checkpoint", "best"],
        ["--checkpoint", "best"],
        store=True,
    ),
    Case(
        "report from a non-UTF-8 spec",
        {"bad.yaml": b"name: x\n\xff: 1\n"},
        ["report", "bad.yaml", "--workdir", "{wd}"],
        ["bad.yaml: cannot read spec", "utf-8"],
        store=True,
    ),
    Case(
        "report --digits 9", {}, ["report", "x", "--workdir", "{wd}", "--digits", "9"], ["--digits"]
    ),
    Case(
        "import missing CSV",
        {},
        ["import-results", "gone.csv", "--study", "s", "--workdir", "{wd}"],
        ["gone.csv", "no such file"],
    ),
    Case(
        "import a directory",
        {"d/x": "x"},
        ["import-results", "d", "--study", "s", "--workdir", "{wd}"],
        ["d: no such file"],
    ),
    Case(
        "import CSV without task column",
        {"r.csv": "system,dp3\nx,1\n"},
        ["import-results", "r.csv", "--study", "s", "--workdir", "{wd}"],
        ["r.csv", "'task' column"],
    ),
    Case(
        "import CSV with text value",
        {"r.csv": "task,dp3\nt1,high\n"},
        ["import-results", "r.csv", "--study", "s", "--workdir", "{wd}"],
        ["r.csv:2, column 'dp3'", "not a number"],
    ),
    Case(
        "import CSV above 100%",
        {"r.csv": "task,dp3\nt1,150\n"},
        ["import-results", "r.csv", "--study", "s", "--workdir", "{wd}"],
        ["r.csv:2", "0-100"],
    ),
    Case(
        "import CSV duplicate task",
        {"r.csv": "task,dp3\nt1,1\nt1,2\n"},
        ["import-results", "r.csv", "--study", "s", "--workdir", "{wd}"],
        ["r.csv:3", "appears twice"],
    ),
    Case(
        "import non-UTF-8 CSV",
        {"r.csv": b"task,dp3\n\xff,1\n"},
        ["import-results", "r.csv", "--study", "s", "--workdir", "{wd}"],
        ["r.csv", "not UTF-8"],
    ),
    Case(
        "import CSV with NUL",
        {"r.csv": b"task,dp3\nt\x001,1\n"},
        ["import-results", "r.csv", "--study", "s", "--workdir", "{wd}"],
        ["r.csv:2", "task"],
    ),
    Case(
        "import --study '..'",
        {"r.csv": GOOD_CSV},
        ["import-results", "r.csv", "--study", "..", "--workdir", "{wd}"],
        ["--study", "invalid study name", "'..'"],
    ),
    Case(
        "import --study with a slash",
        {"r.csv": GOOD_CSV},
        ["import-results", "r.csv", "--study", "a/b", "--workdir", "{wd}"],
        ["--study", "'a/b'"],
    ),
    Case(
        "import without --study",
        {"r.csv": GOOD_CSV},
        ["import-results", "r.csv", "--workdir", "{wd}"],
        ["--study"],
    ),
]


def _write(root: Path, files: dict[str, Any]) -> None:
    for name, content in files.items():
        path = root / name
        path.parent.mkdir(parents=True, exist_ok=True)
        if isinstance(content, bytes):
            path.write_bytes(content)
        elif isinstance(content, str):
            path.write_text(content)
        else:
            path.write_text(yaml.safe_dump(content, sort_keys=False))


def _snapshot(root: Path) -> dict[str, tuple[int, int]]:
    return {
        str(p.relative_to(root)): (p.stat().st_size, p.stat().st_mtime_ns) for p in root.rglob("*")
    }


@pytest.fixture(scope="module", autouse=True)
def _warm(tmp_path_factory: pytest.TempPathFactory) -> None:
    """Plan a valid spec once, so the timing below measures the commands, not first imports."""
    import ablate.execution.scheduler
    import ablate.report.build
    import ablate.tune  # noqa: F401
    from core_policy.envs import benchmark_names, get_benchmark, register_benchmark
    from tests.ablate.conftest import _FakeBenchmark

    if "fake" not in benchmark_names():
        register_benchmark("fake", _FakeBenchmark)
    get_benchmark("metaworld")
    root = tmp_path_factory.mktemp("warm")
    _write(root, {"ok.yaml": FAKE})
    result = runner.invoke(app, ["plan", str(root / "ok.yaml"), "--workdir", str(root / "wd")])
    assert result.exit_code == 0, result.output


def test_the_corpus_is_large_enough() -> None:
    assert len(CASES) >= 40 and len({c.id for c in CASES}) == len(CASES)


@pytest.mark.parametrize("case", CASES, ids=[c.id for c in CASES])
def test_bad_input_exits_2_with_a_clear_message(
    case: Case, fake_benchmark, tmp_path: Path, monkeypatch
) -> None:
    monkeypatch.chdir(tmp_path)
    _write(tmp_path, case.files)
    wd = tmp_path / "wd"
    if case.store:
        from mlflow.tracking import MlflowClient

        wd.mkdir()
        MlflowClient(f"sqlite:///{wd / 'mlflow.db'}").search_experiments()
    before = _snapshot(tmp_path)
    args = [a.format(wd=wd, tmp=tmp_path) for a in case.args]
    result = runner.invoke(app, args)
    text = result.output + (result.stderr or "")
    assert result.exit_code == 2, text
    assert isinstance(result.exception, SystemExit), repr(result.exception)
    assert "Traceback" not in text
    for part in case.expect:
        assert part in text, f"{part!r} not in:\n{text}"
    assert _snapshot(tmp_path) == before, "something was written"
    assert not (tmp_path / "reports").exists()
