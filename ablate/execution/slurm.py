"""`ablate slurm`: run a study inside a SLURM allocation, Ray brought up the documented way.

The batch script is generated here (no submitit): it is the one artifact a user reads when a
job misbehaves, so it stays a plain, readable bash file in the work directory, and `--dry-run`
prints exactly what would be submitted. Inside the allocation it starts a Ray head on the
first node and a Ray worker on every other (`srun --nodes=1 --ntasks=1 -w NODE ray start
--block`, Ray's SLURM pattern), then runs `ablate run SPEC --address HEAD` as the driver on the
first node, with run state on ``--storage`` (shared by every node) and tracking in the work
directory or on ``--tracking-uri``.

Time limits: the job asks SLURM for SIGTERM ``signal_lead_s`` before its limit
(``--signal=B:TERM@N``, delivered to the batch shell). The shell forwards it to the driver,
which stops as on Ctrl-C (runs cancelled and recorded KILLED, leases released) and exits; with
``requeue`` the script then requeues the job, whose next start resumes from the checkpoints.
A job cancelled with `scancel` loses nothing either: every process gets SIGTERM, and whatever
was left RUNNING is found stale and resumed by the next `ablate run` (or `ablate slurm`).
"""

from __future__ import annotations

import re
import shlex
import shutil
import subprocess
import sys
from dataclasses import dataclass, field
from pathlib import Path

_TIME = re.compile(r"^(\d+-)?\d{1,2}(:\d{2}){0,2}$")  # sbatch's forms: MM, HH:MM:SS, D-HH:MM...
FREE_PORT = "import socket; s = socket.socket(); s.bind(('', 0)); print(s.getsockname()[1])"


class SlurmError(ValueError):
    """A request `ablate slurm` cannot submit (a user-facing error, exit code 2)."""


@dataclass(frozen=True)
class SlurmJob:
    """What to submit: the study, the allocation, and where its state lives."""

    spec: str  # a spec path or a study name, as `ablate run` takes it
    workdir: Path
    nodes: int = 1
    cpus_per_node: int = 2
    gpus_per_node: int = 0
    time: str = "04:00:00"
    partition: str | None = None
    account: str | None = None
    sbatch_args: tuple[str, ...] = ()
    storage: str | None = None
    tracking_uri: str | None = None
    overrides: tuple[str, ...] = ()
    max_parallel: int | None = None
    retries: int = 0
    signal_lead_s: int = 120
    requeue: bool = False
    name: str = "ablate"
    python: str = field(default_factory=lambda: sys.executable)
    cwd: Path = field(default_factory=Path.cwd)

    def __post_init__(self) -> None:
        if not _TIME.match(self.time):
            raise SlurmError(f"--time {self.time!r}: expected HH:MM:SS (or D-HH:MM:SS, MM)")
        if self.nodes < 1 or self.cpus_per_node < 1 or self.gpus_per_node < 0:
            raise SlurmError("--nodes and --cpus-per-node must be at least 1, --gpus-per-node 0")
        if self.nodes > 1 and self.storage is None:
            raise SlurmError(
                f"{self.nodes} nodes need --storage on a path every node sees (or s3://...): "
                "run state written on one node's disk cannot be resumed on another"
            )

    @property
    def log_path(self) -> Path:
        return self.workdir / "slurm" / f"{self.name}-%j.log"


def batch_script(job: SlurmJob) -> str:
    """The sbatch script: directives, Ray head and workers, the driver, signal forwarding."""
    q = shlex.quote
    directives = [
        f"--job-name={job.name}",
        f"--nodes={job.nodes}",
        "--ntasks-per-node=1",
        f"--cpus-per-task={job.cpus_per_node}",
        f"--time={job.time}",
        f"--signal=B:TERM@{job.signal_lead_s}",
        f"--output={job.log_path}",
        "--open-mode=append",
    ]
    if job.gpus_per_node:
        directives.append(f"--gpus-per-node={job.gpus_per_node}")
    if job.partition:
        directives.append(f"--partition={job.partition}")
    if job.account:
        directives.append(f"--account={job.account}")
    if job.requeue:
        directives.append("--requeue")
    directives += list(job.sbatch_args)
    run = [job.python, "-m", "ablate.cli", "run", job.spec, "--workdir", str(job.workdir)]
    run += ["--address", "$head_ip:$port", "--no-progress", "--retries", str(job.retries)]
    if job.storage:
        run += ["--storage", job.storage]
    if job.tracking_uri:
        run += ["--tracking-uri", job.tracking_uri]
    if job.max_parallel:
        run += ["--max-parallel", str(job.max_parallel)]
    for item in job.overrides:
        run += ["--set", item]
    driver = " ".join('"$head_ip:$port"' if a == "$head_ip:$port" else q(a) for a in run)
    ray = f"{q(job.python)} -m ray.scripts.scripts"
    resources = f'--num-cpus="$SLURM_CPUS_PER_TASK" --num-gpus={job.gpus_per_node}'
    lines = ["#!/bin/bash", *(f"#SBATCH {d}" for d in directives), ""]
    lines += [
        "# Written by `ablate slurm` (ablate/execution/slurm.py); `ablate slurm --dry-run` prints it.",
        "set -uo pipefail",
        f"cd {q(str(job.cwd))}",
        "export RAY_USAGE_STATS_ENABLED=0 PYTHONUNBUFFERED=1",
        'echo "ablate slurm: job $SLURM_JOB_ID on $SLURM_JOB_NODELIST (restart ${SLURM_RESTART_COUNT:-0})"',
        "",
        "# Ray: the head on the first node, a worker on every other (Ray's SLURM pattern).",
        'mapfile -t nodes < <(scontrol show hostnames "$SLURM_JOB_NODELIST")',
        "head_node=${nodes[0]}",
        "head_ip=$(srun --nodes=1 --ntasks=1 -w \"$head_node\" hostname --ip-address | awk '{print $1}')",
        "# a port free on the head node now (two jobs on one node never share one)",
        f'port=$(srun --nodes=1 --ntasks=1 -w "$head_node" {q(job.python)} -c "{FREE_PORT}")',
        f'srun --nodes=1 --ntasks=1 -w "$head_node" {ray} start --head --block \\',
        f'  --node-ip-address="$head_ip" --port="$port" --include-dashboard=false {resources} &',
        "ray_head=$!",
        f'until {ray} status --address="$head_ip:$port" >/dev/null 2>&1; do',
        '  if ! kill -0 "$ray_head" 2>/dev/null || [ "$SECONDS" -gt 300 ]; then',
        '    echo "ablate slurm: the Ray head did not start (see above)"; exit 1',
        "  fi",
        "  sleep 2",
        "done",
        'for node in "${nodes[@]:1}"; do',
        f'  srun --nodes=1 --ntasks=1 -w "$node" {ray} start --block \\',
        f'    --address="$head_ip:$port" {resources} &',
        "done",
        "",
        "# The driver: SIGTERM before the time limit (--signal) reaches it through this shell;",
        "# it stops as on Ctrl-C (runs recorded KILLED, resumable from their checkpoints).",
        f"{driver} &",
        "driver=$!",
        "stopping=0",
        "trap 'stopping=1; kill -TERM $driver 2>/dev/null' TERM INT",
        'wait "$driver"; status=$?',
        'while kill -0 "$driver" 2>/dev/null; do wait "$driver"; status=$?; done',
        "# The Ray steps (srun ... --block) end with the job: SLURM stops every step left.",
    ]
    if job.requeue:
        lines += [
            'if [ "$stopping" = 1 ]; then',
            '  echo "ablate slurm: stopped before the time limit; requeueing job $SLURM_JOB_ID"',
            '  scontrol requeue "$SLURM_JOB_ID"',
            "fi",
        ]
    lines += [
        'if [ "$stopping" = 1 ]; then echo "ablate slurm: stopped; submit again to resume"; fi',
        'exit "$status"',
    ]
    return "\n".join(lines) + "\n"


@dataclass(frozen=True)
class Submitted:
    job_id: str
    script: Path
    log: Path


def submit(job: SlurmJob) -> Submitted:
    """Write the script into ``<workdir>/slurm/`` and submit it with sbatch."""
    sbatch = shutil.which("sbatch")
    if sbatch is None:
        raise SlurmError("sbatch not found: `ablate slurm` runs where SLURM's commands do")
    folder = job.workdir / "slurm"
    folder.mkdir(parents=True, exist_ok=True)
    script = folder / f"{job.name}.sbatch"
    script.write_text(batch_script(job), encoding="utf-8")
    done = subprocess.run(
        [sbatch, "--parsable", str(script)], capture_output=True, text=True, check=False
    )
    if done.returncode != 0:
        raise SlurmError(f"sbatch refused the job: {done.stderr.strip() or done.stdout.strip()}")
    job_id = done.stdout.strip().split(";")[0]
    return Submitted(job_id, script, Path(str(job.log_path).replace("%j", job_id)))
