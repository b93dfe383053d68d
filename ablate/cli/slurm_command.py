"""`ablate slurm`: submit a study to SLURM (ablate.execution.slurm writes the batch script)."""

from __future__ import annotations

from typing import Annotated

import typer

from ablate.cli.errors import user_errors
from ablate.cli.options import (
    AllowExtendsOutsideOption,
    MaxParallelOpt,
    RetriesOpt,
    SetOption,
    SpecOrStudyArg,
    StorageOpt,
    TrackingUriOption,
    WorkdirOpt,
    load_study_spec,
)
from ablate.workdir import Workdir


def slurm(
    spec: SpecOrStudyArg,
    nodes: Annotated[int, typer.Option("--nodes", min=1, max=10_000, help="nodes")] = 1,
    cpus_per_node: Annotated[
        int, typer.Option("--cpus-per-node", min=1, max=4096, help="CPUs per node for Ray")
    ] = 2,
    gpus_per_node: Annotated[
        int, typer.Option("--gpus-per-node", min=0, max=64, help="GPUs per node for Ray")
    ] = 0,
    time: Annotated[str, typer.Option("--time", help="time limit, HH:MM:SS")] = "04:00:00",
    partition: Annotated[str | None, typer.Option("--partition", help="SLURM partition")] = None,
    account: Annotated[str | None, typer.Option("--account", help="SLURM account")] = None,
    sbatch_arg: Annotated[
        list[str] | None,
        typer.Option("--sbatch-arg", help="one more #SBATCH line, e.g. --sbatch-arg=--qos=low"),
    ] = None,
    signal_lead: Annotated[
        int,
        typer.Option(
            "--signal-lead",
            min=1,
            max=86_400,
            help="seconds before the time limit at which the driver is told to stop",
        ),
    ] = 120,
    requeue: Annotated[
        bool, typer.Option("--requeue", help="requeue the job when its time limit stops it")
    ] = False,
    dry_run: Annotated[bool, typer.Option("--dry-run", help="print the script only")] = False,
    workdir: WorkdirOpt = None,
    tracking_uri: TrackingUriOption = None,
    storage: StorageOpt = None,
    set_: SetOption = None,
    allow_extends_outside: AllowExtendsOutsideOption = False,
    max_parallel: MaxParallelOpt = None,
    retries: RetriesOpt = 0,
) -> None:
    """Run a study on SLURM: Ray on the allocation's nodes, `ablate run` as the driver;
    resumable (submit again) after a time limit or `scancel`."""
    from ablate.execution.slurm import SlurmJob, batch_script, submit

    with user_errors():
        study = load_study_spec(spec, workdir, tracking_uri, set_, allow_extends_outside)
        wd = Workdir.resolve(workdir, tracking_uri, create=False)
        job = SlurmJob(
            spec=spec,
            workdir=wd.root.resolve(),
            nodes=nodes,
            cpus_per_node=cpus_per_node,
            gpus_per_node=gpus_per_node,
            time=time,
            partition=partition,
            account=account,
            sbatch_args=tuple(sbatch_arg or ()),
            storage=storage,
            tracking_uri=tracking_uri,
            overrides=tuple(set_ or ()),
            max_parallel=max_parallel,
            retries=retries,
            signal_lead_s=signal_lead,
            requeue=requeue,
            name=f"ablate-{study.name}",
        )
        if dry_run:
            typer.echo(batch_script(job), nl=False)
            return
        done = submit(job)
    typer.echo(f"submitted job {done.job_id}: study {study.name} on {nodes} node(s)")
    typer.echo(f"  follow: ablate status {study.name} --watch --workdir {wd.root}")
    typer.echo(f"  queue:  squeue -j {done.job_id}")
    typer.echo(f"  log:    {done.log}")
    typer.echo(f"  script: {done.script}")
