"""The tables of a run-records bundle: names, Arrow types, and the checks every row must pass.

Types are explicit (no inference from the first rows), so an empty table still has its
columns and a reader in another language sees the same schema whatever the study held.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

import pyarrow as pa

FORMAT = "ablate-run-records"
VERSION = 1

RUNS, METRICS, EPISODES, PLAN = (
    "runs.parquet",
    "metrics.parquet",
    "episodes.parquet",
    "plan.parquet",
)
SPEC, MANIFEST = "spec.yaml", "manifest.json"
CHECKPOINTS = "checkpoints"  # folder, with --checkpoints

_str, _int, _float, _bool = pa.string(), pa.int64(), pa.float64(), pa.bool_()

RUN_SCHEMA = pa.schema(
    [
        pa.field("run_id", _str, nullable=False),  # unique within the bundle (the source run's id)
        pa.field("kind", _str, nullable=False),  # run | reference
        pa.field("study", _str, nullable=False),
        pa.field("variant", _str, nullable=False),
        pa.field("axis", _str, nullable=False),
        pa.field("task", _str, nullable=False),  # a task name, or "mixed"
        pa.field("seed", _int, nullable=False),
        pa.field("run_key", _str, nullable=False),
        pa.field("status", _str, nullable=False),  # FINISHED | RUNNING | FAILED | KILLED
        pa.field("imported", _bool, nullable=False),  # published numbers (import-results)
        pa.field("name", _str),
        pa.field("params", _int),  # total parameter count
        pa.field("config_json", _str),  # canonical JSON of the identity the run key hashes
        pa.field("code_version", _str),
        pa.field("numerics_digest", _str),
        pa.field("git_commit", _str),
        pa.field("attempts", _int),
        pa.field("run_s", _float),  # wall seconds over every attempt
        pa.field("attempt_s", pa.list_(_float)),  # wall seconds of each attempt, in order
        pa.field("train_s", _float),
        pa.field("eval_s", _float),
        pa.field("demos_s", _float),
        pa.field("host", _str),
        pa.field("start_time", _int),  # ms since the epoch
        pa.field("end_time", _int),
        pa.field("tags_json", _str, nullable=False),  # every tag of the run, as a JSON object
        pa.field("media", pa.list_(_str)),  # artifact paths of recorded rollouts (not carried)
        pa.field("checkpoint", _str),  # checkpoints/<file> when the bundle carries it
    ]
)

METRIC_SCHEMA = pa.schema(
    [
        pa.field("run_id", _str, nullable=False),
        pa.field("key", _str, nullable=False),
        pa.field("step", _int, nullable=False),
        pa.field("value", _float, nullable=False),
        pa.field("timestamp", _int, nullable=False),
    ]
)

EPISODE_SCHEMA = pa.schema(
    [
        pa.field("run_id", _str, nullable=False),
        pa.field("epoch", _int, nullable=False),
        pa.field("task", _str, nullable=False),
        pa.field("eval_seed", _int, nullable=False),
        pa.field("seed", _int, nullable=False),  # the episode's environment seed
        pa.field("success", _bool, nullable=False),
        pa.field("steps", _int),
        pa.field("first_success_step", _int),
    ]
)

PLAN_SCHEMA = pa.schema(
    [
        pa.field("variant", _str, nullable=False),
        pa.field("axis", _str, nullable=False),
        pa.field("task", _str, nullable=False),
        pa.field("seed", _int, nullable=False),
        pa.field("run_key", _str, nullable=False),
        pa.field("tasks", pa.list_(_str), nullable=False),
    ]
)

TABLES = {RUNS: RUN_SCHEMA, METRICS: METRIC_SCHEMA, EPISODES: EPISODE_SCHEMA, PLAN: PLAN_SCHEMA}
KINDS = ("run", "reference")
STATUSES = ("FINISHED", "RUNNING", "FAILED", "KILLED", "SCHEDULED")
SHA256 = re.compile(r"[0-9a-f]{64}")


class BundleError(ValueError):
    """A bundle that cannot be trusted (checksum, missing or truncated file, a row off its
    schema): the message names the file and, where one is to blame, the row. Exit code 2."""


@dataclass(frozen=True)
class FileEntry:
    """A manifest line: what the file must hash to and how many rows it must hold."""

    name: str
    sha256: str
    bytes: int
    rows: int | None  # None for files that are not tables (spec.yaml, checkpoints)
