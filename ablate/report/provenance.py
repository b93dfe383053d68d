"""provenance.json: what a published report stands on, written by `ablate report` itself.

A report in reports/<study>/ is only worth committing if a reader can tell what produced it:
the spec (its digest now, and the digest the study was run with), the code (ablate's code
version and the git commit), every run key it aggregates, the plan it was restricted to (runs
of another configuration it left out, planned runs it lacks; ablate.report.scope), the exact
commands (the `ablate run` the study was launched with and this `ablate report`), wall time
(each `ablate run` invocation, the runs' own time, and the time at least one run was training:
report/busy_time.py), and the machines (this one and the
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
from collections import Counter
from datetime import UTC, datetime
from pathlib import Path
from typing import TYPE_CHECKING, Any

from ablate import vocab
from ablate.code_identity import CODE_VERSION, LIBRARIES, git_state, numerics_digest
from ablate.redact import redact_all
from ablate.report.busy_time import active_spans, union_seconds
from ablate.tracking.reader import attempt_seconds

if TYPE_CHECKING:
    from ablate.report.model import Evidence, ReportOptions, StudyReport
    from ablate.tracking.reader import StudyReader
    from ablate.tracking.scope import Scope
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


def runs_code(runs: list[vocab.RunRecord]) -> dict[str, Any]:
    """The distinct code the reported runs trained with, from their ``ablate.env.*`` tags.

    Runs trained before those tags existed count as "unrecorded"; their code version is still
    in their run key (config.yaml), which is what made them reusable.
    """

    def distinct(field: str) -> dict[str, int]:
        counts: dict[str, int] = {}
        for run in runs:
            value = run.tags.get(vocab.TAG_ENV_PREFIX + field, "unrecorded")
            counts[value] = counts.get(value, 0) + 1
        return dict(sorted(counts.items()))

    fields = ("code_version", "git_commit", "git_dirty", "numerics_digest", *LIBRARIES)
    return {f: distinct(f) for f in fields}


def attempts(reader: StudyReader, runs: list[vocab.RunRecord]) -> dict[str, Any]:
    """How many times the runs were launched, and the seconds of each attempt of a run that
    took more than one (a resumed run's time is every attempt's, not the last one's)."""
    counts: dict[str, int] = {}
    retried = []
    for run in runs:
        n = int(run.tags.get(vocab.TAG_ATTEMPTS) or 1)
        counts[str(n)] = counts.get(str(n), 0) + 1
        if n > 1:
            retried.append(
                {
                    "run": run.name or run.run_key,
                    "run_key": run.run_key,
                    "attempts": n,
                    "attempt_s": [round(v, 1) for v in attempt_seconds(reader.metric_history(run))],
                    "run_s": _round(run.metrics.get(vocab.METRIC_RUN_SECONDS)),
                }
            )
    return {"count": dict(sorted(counts.items(), key=lambda kv: int(kv[0]))), "retried": retried}


def busy_seconds(reader: StudyReader, runs: list[vocab.RunRecord]) -> float:
    """Seconds during which at least one of ``runs`` was training (report/busy_time.py)."""
    spans = []
    for run in runs:
        history = reader.metric_history(run)
        run_s = run.metrics.get(vocab.METRIC_RUN_SECONDS)
        attempt_s = attempt_seconds(history, run_s)
        spans += active_spans([p.timestamp for p in history], attempt_s, run_s)
    return union_seconds(spans)


def _round(value: float | None) -> float | None:
    return None if value is None else round(float(value), 1)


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


def provenance(
    reader: StudyReader,
    report: StudyReport,
    hints: SpecHints | None,
    evidence: Evidence | None = None,
    options: ReportOptions | None = None,
) -> dict[str, Any]:
    """The record, credentials redacted (it is published: see the module docstring)."""
    from ablate.tracking.tracker import command_line

    measured = report.tidy[~report.tidy["imported"].astype(bool)]
    evaluated = set(measured["run_id"])
    runs = [
        r for r in report.records if not r.imported and (r.mlflow_run_id or r.run_key) in evaluated
    ]
    parent_tags = report.info.tags
    invocations = reader.study_wall(report.info)
    run_seconds = [r.metrics.get(vocab.METRIC_RUN_SECONDS) for r in runs]
    busy_s = busy_seconds(reader, runs)
    runs_total_s = sum(s for s in run_seconds if s is not None)
    digest_at_run = parent_tags.get(vocab.TAG_SPEC_DIGEST)
    scope = report.scope
    digest_now = (hints.digest if hints else None) or (scope.digest if scope else None)
    run_keys = sorted(set(measured["run_key"]))
    source = reader.source()
    imported: dict[str, int] = {}
    for run in runs:
        if run.tags.get(vocab.TAG_RECORDS_MANIFEST):
            digest = run.tags[vocab.TAG_RECORDS_MANIFEST]
            imported[digest] = imported.get(digest, 0) + 1
    record = {
        "study": report.study,
        "generated_at": datetime.now(UTC).isoformat(timespec="seconds"),
        "status": status_sentence(report),
        "spec": {
            "path": hints.path if hints else None,
            "digest": digest_now,
            "digest_at_run": digest_at_run,
            "matches_run": matches_run(digest_now, digest_at_run, run_keys, scope),
            "plan": scope.source if scope else None,
            "planned_runs": len(scope.planned) if scope and scope.planned is not None else None,
        },
        "code": code_info(),
        "commands": {"run": parent_tags.get(vocab.TAG_COMMAND), "report": command_line()},
        "environment": {k: os.environ[k] for k in ENV_KEYS if k in os.environ},
        "tracking_uri": source.location if source.kind == "mlflow" else None,
        "read_from": {"kind": source.kind, "location": source.location, **source.details},
        "records": None
        if evidence is None
        else {
            "path": evidence.path.name,
            "manifest_sha256": evidence.manifest_sha256,
            "runs": evidence.runs,
            "bytes": evidence.bytes,
        },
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
            "status": dict(sorted(Counter(r.status for r in runs).items())),
            "hosts": sorted({r.tags.get(vocab.TAG_HOST, "?") for r in runs}),
            "code": runs_code(runs),
            "code_by_variant": code_by_variant(runs),
            "imported_from_records": imported,
            "attempts": attempts(reader, runs),
        },
        "design": {
            "checkpoint_rule": str(report.rule),
            "tasks": sorted(set(measured["task"])),
            "seeds": sorted(int(s) for s in set(measured["seed"])),
            "episodes_per_evaluation": int(measured["episodes"].max()) if len(measured) else 0,
        },
        "report_options": None
        if options is None
        else {
            "reps": options.reps,
            "seed_sd": options.seed_sd,
            "digits": options.digits,
            "resample_tasks": options.resample_tasks,
            "all_configs": options.all_configs,
            "independent_seeds": options.independent_seeds,
            "checkpoint": options.checkpoint,
            "baseline": options.baseline,
            "method": options.method,
        },
        "wall_time": {
            "study_s": round(sum(invocations), 1) if invocations else None,
            "invocations_s": [round(v, 1) for v in invocations],
            "runs_total_s": round(runs_total_s, 1),
            "busy_s": round(busy_s, 1),
            "runs_at_a_time": round(runs_total_s / busy_s, 2) if busy_s > 0 else None,
        },
        "machine": machine_info(),
    }
    return redact_all(record)


def code_by_variant(runs: list[vocab.RunRecord]) -> dict[str, dict[str, int]]:
    """variant -> numerics digest -> runs: which variants' runs trained on other numerics."""
    out: dict[str, dict[str, int]] = {}
    for run in runs:
        digest = run.tags.get(vocab.TAG_ENV_PREFIX + "numerics_digest", "unrecorded")
        by = out.setdefault(run.variant, {})
        by[digest] = by.get(digest, 0) + 1
    return out


def status_sentence(report: StudyReport) -> str:
    """The report's state in one sentence (the README quotes it from here, never by hand)."""
    scope = report.scope
    if scope is not None and scope.planned is not None and not scope.all_configs:
        progress = scope.progress()
        if progress:
            return progress.split("; every number")[0]
        return f"complete: all {len(scope.planned)} planned runs finished"
    n = len({r.mlflow_run_id or r.run_key for r in report.records if not r.imported})
    return f"{n} runs, no plan to measure them against"


def write_provenance(
    reader: StudyReader,
    report: StudyReport,
    hints: SpecHints | None,
    out_dir: Path,
    evidence: Evidence | None = None,
    options: ReportOptions | None = None,
) -> Path:
    path = out_dir / FILE_NAME
    record = provenance(reader, report, hints, evidence, options)
    path.write_text(json.dumps(record, indent=2) + "\n")
    return path
