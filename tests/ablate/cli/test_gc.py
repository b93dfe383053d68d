"""`ablate gc` on a tiny finished study (issue 23, item 6), through the command line.

The study is the tracking tests' fake-benchmark spec with two seeds, written by the real
Tracker into a real MLflow sqlite store: one run finished with its checkpoint logged, one
finished without it, one RUNNING, one KILLED. Beside it: scratch of dead and live attempts,
a killed demo-cache build and the replay map of a demo cache rebuilt since. gc removes exactly
what nothing needs, and --dry-run removes nothing.
"""

from __future__ import annotations

import copy
import json
import os
import tempfile
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from ablate.cli import app
from ablate.plan.runs import plan
from ablate.spec.loading import load_spec
from ablate.tracking.tracker import Tracker
from ablate.workdir import Workdir
from core_policy.checkpoint import file_sha256
from core_policy.data import ReplayBuffer
from core_policy.envs.replay_mmap import map_dir
from core_policy.envs.replay_zarr import Episode, write_replay
from tests.ablate.tracking.conftest import SPEC

# MLflow's sqlite store and CliRunner, in process: no heavy component (seconds, not the fast tier).
pytestmark: list[pytest.MarkDecorator] = []

runner = CliRunner()


def _demo(path: Path, value: float) -> Path:
    eps = [Episode(np.full((10, 16, 3), value, np.float32), np.zeros((10, 3), np.float32),
                   np.zeros((10, 2), np.float32), np.zeros((10, 2, 4), np.float32), 0)]  # fmt: skip
    write_replay(path, eps, ["t"], {"digest": f"d{value}"})
    return path


def _scratch(key: str) -> Path:
    folder = Path(tempfile.mkdtemp(prefix="ablate-run-"))
    (folder / "events.jsonl").write_text(json.dumps({"type": "train", "run_key": key}) + "\n")
    (folder / "latest.ckpt").write_bytes(b"s" * 500)
    return folder


@pytest.fixture
def study(fake_benchmark, write_yaml, tmp_path: Path, monkeypatch: pytest.MonkeyPatch):
    monkeypatch.setenv("CORE_POLICY_CACHE_DIR", str(tmp_path / "user-cache"))
    monkeypatch.delenv("MLFLOW_TRACKING_URI", raising=False)
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path / "tmp"))  # this machine's scratch
    (tmp_path / "tmp").mkdir()
    raw = copy.deepcopy(SPEC) | {"name": "gc-study", "seeds": [0, 1]}
    spec_path = write_yaml("gc.yaml", raw)
    spec = load_spec(spec_path)
    wd = Workdir.resolve(tmp_path / "wd")
    tracker = Tracker(wd)
    exp_id, parent_id = tracker.begin_study(spec)
    dirs, runs = {}, plan(spec)
    for run in runs:
        name = f"{run.variant}-{run.seed}"
        d = dirs[name] = wd.run_dir(run.run_key)
        d.mkdir(parents=True)
        (d / "latest.ckpt").write_bytes(os.urandom(4096))
        (d / "events.jsonl").write_text("{}\n")
        run_id = tracker.start_run(exp_id, parent_id, run, None, attempt=1)
        if name == "dp3-0":  # finished, its checkpoint logged to MLflow
            tracker.finish_run(run_id, str(d / "latest.ckpt"), 0)
        elif name == "dp3-1":  # finished, then its checkpoint damaged: not the one in MLflow
            tracker.finish_run(run_id, str(d / "latest.ckpt"), 0)
            recorded = {"type": "checkpoint", "step": 4, "sha256": file_sha256(d / "latest.ckpt")}
            (d / "events.jsonl").write_text(json.dumps(recorded) + "\n")  # what the journal knew
            (d / "latest.ckpt").write_bytes(os.urandom(4096))  # same size, other bytes
        elif name == "ours-0":  # RUNNING: a live attempt writes its checkpoint right now
            (d / "latest.tmp").write_bytes(b"t" * 100)
        else:  # KILLED: a dead attempt's half-written checkpoint
            (d / "latest.tmp").write_bytes(b"t" * 100)
            tracker.fail_run(run_id, "killed", "KILLED")
    keys = {f"{r.variant}-{r.seed}": r.run_key for r in runs}
    scratch = {"dead": _scratch(keys["ours-1"]), "live": _scratch(keys["ours-0"])}
    wd.data_dir.mkdir()
    # A killed build's copy (its pid is above Linux's PID_MAX_LIMIT: no such process).
    partial = wd.data_dir / ".metaworld-x.zarr.tmp-4194305-0123abcd"
    partial.mkdir()
    (partial / "chunk").write_bytes(b"p" * 300)
    os.utime(partial / "chunk", (1, 1))
    demos = _demo(wd.data_dir / "metaworld-y.zarr", 1.0)
    ReplayBuffer.load(demos, mmap_above_bytes=100)  # its point clouds memory-mapped
    _demo(demos, 2.0)  # the demo cache was rebuilt since: the map is stale
    return spec_path, wd, dirs, scratch, partial, demos


def _bytes(paths: list[Path]) -> int:
    return sum(f.stat().st_size for p in paths for f in ([p] if p.is_file() else p.rglob("*")))


def test_gc_removes_only_what_no_run_needs_and_dry_run_nothing(study) -> None:
    """One test: the store takes most of its time to create (MLflow's migrations)."""
    spec_path, wd, dirs, scratch, partial, demos = study
    stale = [p for p in map_dir(demos).iterdir() if p.suffix in (".npy", ".json")]
    garbage = [dirs["dp3-0"], dirs["ours-1"] / "latest.tmp", scratch["dead"], partial, *stale]
    expected, count = _bytes(garbage), 4 + len(stale)

    dry = runner.invoke(app, ["gc", "gc-study", "--workdir", str(wd.root), "--dry-run"])
    assert dry.exit_code == 0, dry.output
    assert "would free" in dry.output and f"({expected:,} bytes) in {count} items" in dry.output
    assert "checkpoint verified in MLflow" in dry.output
    assert all(p.exists() for p in [*dirs.values(), *scratch.values(), *garbage])

    result = runner.invoke(app, ["gc", str(spec_path), "--workdir", str(wd.root)])
    assert result.exit_code == 0, result.output
    assert "freed" in result.output and f"({expected:,} bytes) in {count} items" in result.output
    assert not any(p.exists() for p in garbage)
    assert not dirs["dp3-0"].exists()  # its checkpoint is in MLflow, byte for byte
    assert dirs["dp3-1"].exists()  # finished, but this checkpoint is not MLflow's
    assert (dirs["ours-0"] / "latest.tmp").exists()  # RUNNING: nothing of it is touched
    assert (dirs["ours-1"] / "latest.ckpt").exists()  # KILLED: its checkpoint resumes it
    assert scratch["live"].exists() and (demos / "zarr.json").exists()
    assert "its run is RUNNING" in result.output and "not finished (KILLED)" in result.output
    assert "its checkpoint is damaged (its sha256 is none its journal recorded)" in result.output

    again = runner.invoke(app, ["gc", "gc-study", "--workdir", str(wd.root), "--dry-run"])
    assert again.exit_code == 0 and "would free 0 B (0 bytes) in 0 items" in again.output
    unknown = runner.invoke(app, ["gc", "no-such-study", "--workdir", str(wd.root)])
    assert unknown.exit_code == 2
    assert "no-such-study" in unknown.output and "gc-study" in unknown.output
