"""`ablate slurm` against a real slurmctld and slurmd on this machine (tests/ablate/_slurm.py):
a study completes, a cancelled job resumes to the same final losses, a job stopped by its time
limit leaves nothing RUNNING and resumes; (the script itself: tests/ablate/cli/test_slurm_script.py)."""

from __future__ import annotations

import json
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pytest

from ablate.tracking.results import load_study_runs
from ablate.workdir import Workdir
from tests.ablate._cluster import NODE_ENV
from tests.ablate._slurm import Slurm, slurm_cluster
from tests.ablate.conftest import tiny_study

pytestmark = [pytest.mark.slurm, pytest.mark.subprocess, pytest.mark.ray, pytest.mark.sim]

STUDY = "slurm-tiny"
# Long enough (~25 s of training here) that a cancel after epoch 30 lands mid-training; a
# checkpoint every 20 epochs to resume from.
LONG = ("--set", "train.epochs=120", "--set", "eval.every_epochs=20")
# The time-limit case: slurmctld checks limits every ~30 s, so the warning signal lands up to
# ~30 s after the start; the study must outlast that on a fast machine too.
LONGER = ("--set", "train.epochs=300", "--set", "eval.every_epochs=30")


@pytest.fixture(scope="module")
def slurm(tmp_path_factory: pytest.TempPathFactory):
    with slurm_cluster(tmp_path_factory.mktemp("slurm")) as cluster:
        yield cluster


@pytest.fixture(scope="module")
def spec_path(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("spec") / "slurm.yaml"
    path.write_text(json.dumps(tiny_study(name=STUDY, seeds=[0])))  # 2 runs: dp3, ours
    return path


def submit(slurm: Slurm, spec: Path, workdir: Path, *more: str) -> str:
    ray_tmp = tempfile.mkdtemp(prefix="ray-")  # short: Ray's socket paths have a length limit
    env = {**slurm.env, **NODE_ENV, "RAY_TMPDIR": ray_tmp}
    cmd = [sys.executable, "-m", "ablate.cli", "slurm", str(spec), "--workdir", str(workdir)]
    done = subprocess.run(
        [*cmd, "--cpus-per-node", "2", *more], env=env, capture_output=True, text=True,
        timeout=120, cwd=spec.parent,
    )  # fmt: skip
    assert done.returncode == 0, done.stdout + done.stderr
    found = re.search(r"submitted job (\d+)", done.stdout)
    assert found and "ablate status" in done.stdout and "squeue -j" in done.stdout, done.stdout
    return found.group(1)


def runs_of(workdir: Path) -> dict[str, tuple[str, float | None]]:
    """run key -> (latest status, final loss) of the study's trained runs."""
    uri = Workdir.resolve(workdir, create=False).tracking_uri
    out: dict[str, tuple[str, float | None]] = {}
    for r in load_study_runs(uri, STUDY):  # oldest first: the latest attempt wins
        out[r.run_key] = (r.status, r.metrics.get("loss"))
    return out


def log_of(workdir: Path, job_id: str) -> str:
    return (workdir / "slurm" / f"ablate-{STUDY}-{job_id}.log").read_text()


def test_a_study_completes_and_a_cancelled_job_resumes_to_the_same_final_losses(
    slurm: Slurm, spec_path: Path, tmp_path: Path
) -> None:
    """One test, so that the reference and the resumed study share a worker (and a SLURM)."""
    reference = tmp_path / "complete"
    job = submit(slurm, spec_path, reference, "--time", "00:10:00", *LONG)
    assert slurm.wait(job) == "COMPLETED", log_of(reference, job)
    runs = runs_of(reference)
    assert len(runs) == 2 and {s for s, _ in runs.values()} == {"FINISHED"}
    assert slurm.accounted(job) == "COMPLETED"  # sacct, from the job-completion log
    log = log_of(reference, job)
    assert f"ablate slurm: job {job}" in log and "2 trained" in log and "resumed" not in log
    print(f"SLURM up in {slurm.started_s:.2f}s")

    workdir = tmp_path / "cancelled"
    job = submit(slurm, spec_path, workdir, "--time", "00:10:00", *LONG)
    deadline = time.monotonic() + 240
    while not any(_trained_epochs(j) >= 30 for j in workdir.glob("runs/*/events.jsonl")):
        assert slurm.state(job) in ("PENDING", "RUNNING"), log_of(workdir, job)
        assert time.monotonic() < deadline, "no run reached epoch 30"
        time.sleep(0.5)
    slurm.run("scancel", job)
    assert slurm.wait(job) == "CANCELLED"
    again = submit(slurm, spec_path, workdir, "--time", "00:10:00", *LONG)
    assert slurm.wait(again) == "COMPLETED", log_of(workdir, again)
    resumed = runs_of(workdir)
    assert resumed.keys() == runs.keys()
    assert {s for s, _ in resumed.values()} == {"FINISHED"}
    for key, (_, loss) in runs.items():
        assert resumed[key][1] == loss, key  # resumed exactly: the same final loss
    assert "resumed from epoch" in log_of(workdir, again)


def test_a_time_limit_stops_the_study_cleanly_and_it_resumes(
    slurm: Slurm, spec_path: Path, tmp_path: Path
) -> None:
    """A 1-minute limit and SIGTERM 55 s before it (slurmctld checks limits every 30 s or so):
    the driver stops at once, records its runs KILLED and exits; nothing is left RUNNING, and
    the next submission finishes the study from the checkpoints."""
    workdir = tmp_path / "wd"
    job = submit(slurm, spec_path, workdir, "--time", "00:01:00", "--signal-lead", "55", *LONGER)
    slurm.wait(job, timeout_s=180)
    log = log_of(workdir, job)
    assert "stopped; submit again to resume" in log, log
    assert "RUNNING" not in {s for s, _ in runs_of(workdir).values()}
    again = submit(slurm, spec_path, workdir, "--time", "00:10:00", *LONGER)
    assert slurm.wait(again) == "COMPLETED", log_of(workdir, again)
    assert {s for s, _ in runs_of(workdir).values()} == {"FINISHED"}


def _trained_epochs(journal: Path) -> int:
    steps = [0]
    for line in journal.read_text().splitlines():
        try:
            event = json.loads(line)
        except ValueError:
            continue
        if event.get("type") == "train":
            steps.append(int(event.get("step", 0)))
    return max(steps)
