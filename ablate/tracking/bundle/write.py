"""Write a run-records bundle from any reader: `ablate export`, and the records/ of every report.

The files are deterministic: the same runs give the same bytes (rows in a fixed order, no
write time in them), so a report written again over unchanged runs leaves its committed records
as they were. The bundle is written beside its destination and moved into place, so a folder
of records is always whole; an existing folder is replaced only if it is a bundle itself.
"""

from __future__ import annotations

import hashlib
import io
import json
import os
import shutil
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pyarrow as pa
import pyarrow.parquet as pq

from ablate import vocab
from ablate.code_identity import CODE_VERSION
from ablate.redact import redact, redact_all
from ablate.tracking.bundle import schema as S
from ablate.tracking.reader import RecordedPlan, StudyReader, attempt_seconds
from ablate.tracking.results import StudyInfo

TAG_PREFIXES = ("ablate.", "mlflow.note.content")  # the tags a bundle keeps (no local paths)


@dataclass(frozen=True)
class Written:
    """A bundle on disk: where, and the sha256 of its manifest (its identity)."""

    path: Path
    manifest_sha256: str
    runs: int
    bytes: int


def _kept_tags(tags: dict[str, str]) -> dict[str, str]:
    return {k: redact(v) for k, v in sorted(tags.items()) if k.startswith(TAG_PREFIXES)}


def _float(value: Any) -> float | None:
    return None if value is None else float(value)


def _run_row(
    reader: StudyReader, rec: vocab.RunRecord, history: list, checkpoint: str | None
) -> dict[str, Any]:
    from core_policy.digest import canonical_json

    tags = rec.tags
    config = None if rec.imported else reader.config(rec)
    run_s = rec.metrics.get(vocab.METRIC_RUN_SECONDS)
    phase = lambda name: _float(rec.metrics.get(f"{vocab.METRIC_PHASE_PREFIX}{name}_s"))  # noqa: E731
    return {
        "run_id": rec.mlflow_run_id or rec.run_key,
        "kind": vocab.KIND_REFERENCE if rec.imported else vocab.KIND_RUN,
        "study": rec.study,
        "variant": rec.variant,
        "axis": rec.axis,
        "task": rec.task,
        "seed": rec.seed,
        "run_key": rec.run_key,
        "status": rec.status,
        "imported": rec.imported,
        "name": rec.name,
        "params": rec.params,
        "config_json": None if config is None else canonical_json(config),
        "code_version": tags.get(vocab.TAG_ENV_PREFIX + "code_version"),
        "numerics_digest": tags.get(vocab.TAG_ENV_PREFIX + "numerics_digest"),
        "git_commit": tags.get(vocab.TAG_GIT_COMMIT),
        "attempts": int(tags[vocab.TAG_ATTEMPTS]) if tags.get(vocab.TAG_ATTEMPTS) else None,
        "run_s": _float(run_s),
        "attempt_s": attempt_seconds(history, run_s),
        "train_s": phase("train"),
        "eval_s": phase("eval"),
        "demos_s": phase("demos"),
        "host": tags.get(vocab.TAG_HOST),
        "start_time": rec.start_time,
        "end_time": rec.end_time,
        "tags_json": json.dumps(_kept_tags(tags), sort_keys=True),
        "media": reader.rollouts(rec),
        "checkpoint": checkpoint,
    }


def _table_bytes(rows: list[dict[str, Any]], schema: pa.Schema) -> bytes:
    table = pa.Table.from_pylist(rows, schema=schema)
    buf = io.BytesIO()
    pq.write_table(table, buf, compression="zstd")
    return buf.getvalue()


def write_bundle(
    reader: StudyReader,
    info: StudyInfo,
    records: Sequence[vocab.RunRecord],
    out: Path,
    *,
    plan: RecordedPlan | None,
    spec_text: str | None,
    checkpoints: bool = False,
) -> Written:
    """Write ``records`` (runs of ``info``'s study, as ``reader`` gives them) into ``out``.

    ``info`` is the study as it is presented (rule, baseline, method, variant order): a report
    recomputed from the bundle presents it the same way. ``plan``: the runs the spec planned.
    """
    out = Path(out)
    _check_replaceable(out)
    runs, metrics, episodes = [], [], []
    tmp = out.with_name(f".{out.name}.writing-{os.getpid()}")
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    try:
        for rec in records:
            run_id = rec.mlflow_run_id or rec.run_key
            history = reader.metric_history(rec)
            metrics += [
                {
                    "run_id": run_id,
                    "key": p.key,
                    "step": p.step,
                    "value": p.value,
                    "timestamp": p.timestamp,
                }
                for p in sorted(history, key=lambda p: (p.key, p.step, p.timestamp))
            ]
            rows = sorted(
                reader.episode_rows(rec),
                key=lambda r: (
                    int(r["epoch"]),
                    str(r["task"]),
                    int(r["eval_seed"]),
                    int(r["seed"]),
                ),
            )
            episodes += [
                {
                    "run_id": run_id,
                    "epoch": int(r["epoch"]),
                    "task": str(r["task"]),
                    "eval_seed": int(r["eval_seed"]),
                    "seed": int(r["seed"]),
                    "success": bool(r["success"]),
                    "steps": _int(r.get("steps")),
                    "first_success_step": _int(r.get("first_success_step")),
                }
                for r in rows
            ]
            carried = None
            if checkpoints and rec.status == "FINISHED" and not rec.imported:
                carried = _carry_checkpoint(reader, rec, tmp, run_id)
            runs.append(_run_row(reader, rec, history, carried))
        plan_rows = [
            {
                "variant": p.variant,
                "axis": p.axis,
                "task": p.task,
                "seed": p.seed,
                "run_key": p.run_key,
                "tasks": [p.task] if p.task != vocab.MIXED else list(plan.tasks),
            }
            for p in (plan.planned if plan else [])
        ]
        files: dict[str, dict[str, Any]] = {}
        for name, rows_, schema in (
            (S.RUNS, runs, S.RUN_SCHEMA),
            (S.METRICS, metrics, S.METRIC_SCHEMA),
            (S.EPISODES, episodes, S.EPISODE_SCHEMA),
            (S.PLAN, plan_rows, S.PLAN_SCHEMA),
        ):
            data = _table_bytes(rows_, schema)
            (tmp / name).write_bytes(data)
            files[name] = _entry(data, len(rows_))
        if spec_text is not None:
            data = spec_text.encode("utf-8")
            (tmp / S.SPEC).write_bytes(data)
            files[S.SPEC] = _entry(data, None)
        for path in sorted((tmp / S.CHECKPOINTS).glob("*")) if checkpoints else []:
            files[f"{S.CHECKPOINTS}/{path.name}"] = _entry(path.read_bytes(), None)
        manifest = {
            "format": S.FORMAT,
            "version": S.VERSION,
            "study": _study_section(reader, info),
            "plan": None
            if plan is None
            else {"description": plan.description, "tasks": list(plan.tasks)},
            "written_by": {"code_version": CODE_VERSION},
            "files": files,
        }
        text = json.dumps(redact_all(manifest), indent=2, sort_keys=True) + "\n"
        (tmp / S.MANIFEST).write_text(text, encoding="utf-8")
        size = sum(f.stat().st_size for f in tmp.rglob("*") if f.is_file())
        if out.exists():
            shutil.rmtree(out)
        os.replace(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    digest = hashlib.sha256(text.encode("utf-8")).hexdigest()
    return Written(out, digest, len(runs), size)


def _int(value: Any) -> int | None:
    return None if value is None else int(value)


def _entry(data: bytes, rows: int | None) -> dict[str, Any]:
    return {"sha256": hashlib.sha256(data).hexdigest(), "bytes": len(data), "rows": rows}


def _study_section(reader: StudyReader, info: StudyInfo) -> dict[str, Any]:
    return {
        "name": info.name,
        "baseline": info.baseline,
        "method": info.method,
        "benchmark": info.benchmark,
        "checkpoint_rule": info.checkpoint_rule,
        "variant_order": list(info.variant_order),
        "reference_categories": dict(sorted(info.reference_categories.items())),
        "parent_tags": _kept_tags(info.tags),
        "wall_s": [round(float(v), 3) for v in reader.study_wall(info)],
    }


def _carry_checkpoint(
    reader: StudyReader, rec: vocab.RunRecord, tmp: Path, run_id: str
) -> str | None:
    scratch = tmp / ".scratch"
    local = reader.checkpoint(rec, scratch)
    if local is None:
        return None
    name = f"{S.CHECKPOINTS}/{run_id}.ckpt"
    (tmp / S.CHECKPOINTS).mkdir(exist_ok=True)
    shutil.move(str(local), tmp / name)
    shutil.rmtree(scratch, ignore_errors=True)
    return name


def _check_replaceable(out: Path) -> None:
    """Refuse to replace a folder that is not a bundle (a user's folder is never deleted)."""
    if out.exists() and (
        not out.is_dir() or (any(out.iterdir()) and not (out / S.MANIFEST).is_file())
    ):
        raise S.BundleError(
            f"{out}: exists and is not a records bundle (no {S.MANIFEST}); choose another --out"
        )


def copy_bundle(src: Path, out: Path) -> None:
    """A bundle as it is, byte for byte (a report recomputed from records keeps them)."""
    if Path(src).resolve() == Path(out).resolve():
        return
    _check_replaceable(out)
    tmp = out.with_name(f".{out.name}.writing-{os.getpid()}")
    shutil.rmtree(tmp, ignore_errors=True)
    shutil.copytree(src, tmp)
    if out.exists():
        shutil.rmtree(out)
    os.replace(tmp, out)
