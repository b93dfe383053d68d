"""A real SLURM on this machine for the tests: munged, slurmctld and slurmd, loopback only.

Debian's slurm-wlm and munge (`.ci/run` installs them): a munge key in a temporary directory,
a generated slurm.conf with this host as the only node and its CPUs, no cgroup plugins
(proctrack/linuxproc, task/none), no accounting daemon: finished jobs are read from the
job-completion log (`sacct -c`). slurmd runs as root, as SLURM requires to start job steps as
their user. Where SLURM cannot start the tests skip, unless $ABLATE_REQUIRE_SLURM is set
(`.ci/run` sets it): then they fail.
"""

from __future__ import annotations

import contextlib
import os
import random
import shutil
import socket
import subprocess
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest

DAEMONS = ("munged", "slurmctld", "slurmd")
FINAL = {"COMPLETED", "FAILED", "CANCELLED", "TIMEOUT", "NODE_FAIL", "PREEMPTED", "OUT_OF_MEMORY"}


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _missing() -> str | None:
    found = {d: shutil.which(d) or shutil.which(d, path="/usr/sbin") for d in DAEMONS}
    if not all(found.values()) or not shutil.which("sbatch"):
        return "Debian's slurm-wlm and munge are not installed"
    if os.geteuid() != 0:
        return "slurmd must run as root"
    return None


@dataclass
class Slurm:
    root: Path
    env: dict[str, str]
    started_s: float

    def run(self, *cmd: str) -> str:
        done = subprocess.run(cmd, env=self.env, capture_output=True, text=True, timeout=60)
        assert done.returncode == 0, f"{cmd}: {done.stderr}"
        return done.stdout

    def state(self, job_id: str) -> str:
        out = self.run("scontrol", "show", "job", job_id, "-o")
        return out.split("JobState=")[1].split()[0]

    def wait(self, job_id: str, timeout_s: float = 300) -> str:
        deadline = time.monotonic() + timeout_s
        while (state := self.state(job_id)) not in FINAL:
            assert time.monotonic() < deadline, f"job {job_id} still {state} after {timeout_s}s"
            time.sleep(1)
        return state

    def accounted(self, job_id: str) -> str:
        """The job's state as sacct reports it (from the job-completion log)."""
        out = self.run("sacct", "-c", "-n", "-P", "-j", job_id, "-o", "JobID,State")
        return dict(line.split("|") for line in out.split())[job_id]


def _conf(root: Path, host: str, ports: tuple[int, int]) -> str:
    return "\n".join([
        "ClusterName=ablate-test",
        f"SlurmctldHost={host}(127.0.0.1)",
        "SlurmUser=root",
        "SlurmdUser=root",
        "AuthType=auth/munge",
        f"AuthInfo=socket={root}/munge.sock",
        "CredType=cred/munge",
        f"SlurmctldPort={ports[0]}",
        f"SlurmdPort={ports[1]}",
        f"StateSaveLocation={root}/state",
        f"SlurmdSpoolDir={root}/spool",
        f"SlurmctldPidFile={root}/slurmctld.pid",
        f"SlurmdPidFile={root}/slurmd.pid",
        f"SlurmctldLogFile={root}/slurmctld.log",
        f"SlurmdLogFile={root}/slurmd.log",
        "ProctrackType=proctrack/linuxproc",
        "TaskPlugin=task/none",
        "JobAcctGatherType=jobacct_gather/none",
        "AccountingStorageType=accounting_storage/none",
        "JobCompType=jobcomp/filetxt",
        f"JobCompLoc={root}/jobcomp.txt",
        "SchedulerType=sched/backfill",
        "SelectType=select/cons_tres",
        "SelectTypeParameters=CR_Core",
        "ReturnToService=2",
        "MpiDefault=none",
        "KillWait=15",
        "MinJobAge=3600",
        f"FirstJobId={random.randint(1000, 900_000)}",  # two test SLURMs: other job ids
        f"NodeName={host} NodeAddr=127.0.0.1 CPUs={os.cpu_count() or 1} State=UNKNOWN",
        f"PartitionName=debug Nodes={host} Default=YES MaxTime=INFINITE State=UP",
    ]) + "\n"  # fmt: skip


@contextlib.contextmanager
def slurm_cluster(root: Path) -> Iterator[Slurm]:
    """Start munged, slurmctld and slurmd under ``root``; stop them (and their jobs) after."""
    why = _missing()
    if why is not None:
        if os.environ.get("ABLATE_REQUIRE_SLURM"):
            pytest.fail(f"SLURM is required here ($ABLATE_REQUIRE_SLURM) but {why}")
        pytest.skip(why)
    t0 = time.monotonic()
    for sub in ("state", "spool"):
        (root / sub).mkdir(parents=True)
    key = root / "munge.key"
    key.write_bytes(os.urandom(1024))
    key.chmod(0o400)
    host = socket.gethostname().split(".")[0]
    conf = root / "slurm.conf"
    conf.write_text(_conf(root, host, (_free_port(), _free_port())))
    env = {**os.environ, "SLURM_CONF": str(conf)}
    sbin = "/usr/sbin"
    subprocess.run(
        [shutil.which("munged") or f"{sbin}/munged", f"--key-file={key}", f"--socket={root}/munge.sock",
         f"--pid-file={root}/munged.pid", f"--log-file={root}/munged.log",
         f"--seed-file={root}/munge.seed", "--force"], check=True, env=env,
    )  # fmt: skip
    subprocess.run([shutil.which("slurmctld") or f"{sbin}/slurmctld", "-c"], check=True, env=env)
    subprocess.run([shutil.which("slurmd") or f"{sbin}/slurmd"], check=True, env=env)
    slurm = Slurm(root, env, 0.0)
    try:
        deadline = time.monotonic() + 60
        while "idle" not in slurm.run("sinfo", "-h", "-o", "%t"):
            if time.monotonic() > deadline:
                raise RuntimeError(f"slurmd never came up:\n{(root / 'slurmd.log').read_text()}")
            time.sleep(0.5)
        slurm.started_s = time.monotonic() - t0
        yield slurm
    finally:
        subprocess.run(["scancel", "--full", "-u", "root"], env=env, check=False, timeout=30)
        time.sleep(1)
        for pid_file in ("slurmd.pid", "slurmctld.pid", "munged.pid"):
            with contextlib.suppress(OSError, ValueError):
                os.kill(int((root / pid_file).read_text().strip()), 15)
