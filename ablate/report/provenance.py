"""provenance.json: what a published report stands on, written by `ablate report` itself.

A report in reports/<study>/ is only worth committing if a reader can tell what produced it:
the spec (its digest now, and the digest the study was run with), the code (ablate's code
version and the git commit), every run key it aggregates, the plan it was restricted to (runs
of another configuration it left out, planned runs it lacks; ablate.report.scope), the exact
commands (the `ablate run` the study was launched with and this `ablate report`), wall time
(each `ablate run` invocation and the runs' own time), and the machines (this one and the
hosts that trained the runs). It is published with the report, so every string in it passes
through :func:`ablate.redact.redact_all`: a tracking URI's password, a presigned URL's signature
in a command line or an environment variable never reaches a committed file.
"""

from __future__ import annotations

import dataclasses
import importlib.metadata
import json
import os
import platform
import socket
from datetime import UTC, datetime
from pathlib import Path
from typing import TYPE_CHECKING, Any

from mlflow.tracking import MlflowClient

from ablate import records as R
from ablate.code_identity import CODE_VERSION, LIBRARIES, git_state, numerics_digest
from ablate.redact import redact_all

if TYPE_CHECKING:
    from ablate.report.model import StudyReport
    from ablate.report.scope import Scope
    from ablate.tracking.studies import SpecHints

FILE_NAME = "provenance.json"
# Environment variables that change what the commands above read or write.
ENV_KEYS = ("ABLATE_WORKDIR", "MLFLOW_TRACKING_URI", "RAY_ADDRESS")


def code_info() -> dict[str, Any]:
    """The code writing this report (the runs' own code is in ``runs.code``)."""
    commit, dirty = git_state()
    return {
        "code_version": CODE_VERSION,
        "numerics_digest": numerics_digest(),
        "git_commit": commit,
        "git_dirty": dirty,
        "ablate": importlib.metadata.version("ablate"),
    }


def runs_code(runs: list) -> dict[str, Any]:
    """The distinct code the reported runs trained with, from their ``ablate.env.*`` tags.

    Runs trained before those tags existed count as "unrecorded"; their code version is still
    in their run key (config.yaml), which is what made them reusable.
    """

    def distinct(field: str) -> dict[str, int]:
        counts: dict[str, int] = {}
        for run in runs:
            value = run.data.tags.get(R.TAG_ENV_PREFIX + field, "unrecorded")
            counts[value] = counts.get(value, 0) + 1
        return dict(sorted(counts.items()))

    fields = ("code_version", "git_commit", "git_dirty", "numerics_digest", *LIBRARIES)
    return {f: distinct(f) for f in fields}


def matches_run(
    digest_now: str | None, digest_at_run: str | None, run_keys: list[str], scope: Scope | None
) -> bool | None:
    """Whether the report is its spec: the spec's digest is the one the study ran with, and
    every reported run key is one the spec plans. None when neither can be checked."""
    checks = []
    if digest_now and digest_at_run:
        checks.append(digest_now == digest_at_run)
    if scope is not None and scope.planned is not None:
        planned = {p.run_key for p in scope.planned}
        checks.append(all(k in planned for k in run_keys))
    return all(checks) if checks else None


def machine_info() -> dict[str, Any]:
    versions = {}
    for package in ("torch", "mlflow", "ray", "metaworld", "mujoco"):
        try:
            versions[package] = importlib.metadata.version(package)
        except importlib.metadata.PackageNotFoundError:
            versions[package] = None
    return {
        "host": socket.gethostname(),
        "platform": platform.platform(),
        "cpus": os.cpu_count(),
        "python": platform.python_version(),
        **versions,
    }


def provenance(tracking_uri: str, report: StudyReport, hints: SpecHints | None) -> dict[str, Any]:
    """The record, credentials redacted (it is published: see the module docstring)."""
    from ablate.tracking.tracker import command_line

    client = MlflowClient(tracking_uri)
    measured = report.tidy[~report.tidy["imported"].astype(bool)]
    run_ids = sorted(set(measured["run_id"]))
    runs = [client.get_run(run_id) for run_id in run_ids]
    parent = client.get_run(report.info.parent_run_id) if report.info.parent_run_id else None
    parent_tags = parent.data.tags if parent else {}
    invocations = (
        [m.value for m in client.get_metric_history(parent.info.run_id, R.METRIC_STUDY_WALL)]
        if parent
        else []
    )
    run_seconds = [r.data.metrics.get(R.METRIC_RUN_SECONDS) for r in runs]
    digest_at_run = parent_tags.get(R.TAG_SPEC_DIGEST)
    scope = report.scope
    digest_now = (hints.digest if hints else None) or (scope.digest if scope else None)
    run_keys = sorted(set(measured["run_key"]))
    record = {
        "study": report.study,
        "generated_at": datetime.now(UTC).isoformat(timespec="seconds"),
        "spec": {
            "path": hints.path if hints else None,
            "digest": digest_now,
            "digest_at_run": digest_at_run,
            "matches_run": matches_run(digest_now, digest_at_run, run_keys, scope),
            "plan": scope.source if scope else None,
            "planned_runs": len(scope.planned) if scope and scope.planned is not None else None,
        },
        "code": code_info(),
        "commands": {"run": parent_tags.get(R.TAG_COMMAND), "report": command_line()},
        "environment": {k: os.environ[k] for k in ENV_KEYS if k in os.environ},
        "tracking_uri": tracking_uri,
        "run_keys": run_keys,
        "left_out_runs": {
            "count": len(scope.left_out) if scope else 0,
            "keys": sorted({r.run_key for r in scope.left_out}) if scope else [],
        },
        # Planned runs without a FINISHED run: "absent" (never started) or their status.
        "missing_runs": [
            {**dataclasses.asdict(p), "status": status}
            for p, status in (scope.unfinished if scope else [])
        ],
        "runs": {
            "count": len(runs),
            "status": {
                s: int(n)
                for s, n in measured.groupby("run_id")["status"].first().value_counts().items()
            },
            "hosts": sorted({r.data.tags.get(R.TAG_HOST, "?") for r in runs}),
            "code": runs_code(runs),
        },
        "design": {
            "checkpoint_rule": str(report.rule),
            "tasks": sorted(set(measured["task"])),
            "seeds": sorted(int(s) for s in set(measured["seed"])),
            "episodes_per_evaluation": int(measured["episodes"].max()) if len(measured) else 0,
        },
        "wall_time": {
            "study_s": round(sum(invocations), 1) if invocations else None,
            "invocations_s": [round(v, 1) for v in invocations],
            "runs_total_s": round(sum(s for s in run_seconds if s is not None), 1),
        },
        "machine": machine_info(),
    }
    return redact_all(record)


def write_provenance(
    tracking_uri: str, report: StudyReport, hints: SpecHints | None, out_dir: Path
) -> Path:
    path = out_dir / FILE_NAME
    path.write_text(json.dumps(provenance(tracking_uri, report, hints), indent=2) + "\n")
    return path
