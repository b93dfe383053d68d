"""Open a run-records bundle, check every byte and row of it, and read it as a StudyReader.

Nothing of a bundle is used before all of it is checked: each file the manifest lists must
exist, hash to its sha256 and hold its row count; each table must have exactly its schema; each
row must pass its checks (a known kind and status, unique run ids, JSON that parses, a run key
that is the sha256 of its recorded config, metric and episode rows that belong to a run). The
first problem found is a :class:`BundleError` naming the file and the row.
"""

from __future__ import annotations

import hashlib
import json
import shutil
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import Any

import pyarrow as pa
import pyarrow.parquet as pq

from ablate import vocab
from ablate.tracking.bundle import schema as S
from ablate.tracking.reader import MetricPoint, RecordedPlan, Source, flatten
from ablate.tracking.results import (
    EpisodeOutcomes,
    StudyInfo,
    UnknownStudyError,
    eval_points,
)


@dataclass
class Bundle:
    """A checked bundle: its manifest, its tables as rows, and where it lives."""

    path: Path
    manifest: dict[str, Any]
    manifest_sha256: str
    runs: list[dict[str, Any]]
    metrics: list[dict[str, Any]]
    episodes: list[dict[str, Any]]
    plan: list[dict[str, Any]]
    spec_text: str | None = None
    size: int = 0

    @property
    def study(self) -> str:
        return str(self.manifest["study"]["name"])


def open_bundle(path: str | Path) -> Bundle:
    """Read and check the bundle at ``path`` (see the module docstring)."""
    root = Path(path)
    if not root.is_dir():
        raise S.BundleError(f"{root}: no such records folder")
    manifest_path = root / S.MANIFEST
    try:
        text = manifest_path.read_text(encoding="utf-8")
        manifest = json.loads(text)
    except FileNotFoundError:
        raise S.BundleError(f"{manifest_path}: missing (not a records bundle)") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise S.BundleError(f"{manifest_path}: cannot be read: {e}") from None
    _check_manifest(manifest_path, manifest)
    files = manifest["files"]
    for name in (*S.TABLES, *(n for n in files if n not in S.TABLES)):
        if name not in files:
            raise S.BundleError(f"{manifest_path}: lists no {name}")
        _check_file(root, name, files[name])
    tables = {
        name: _read_table(root / name, schema, files[name]) for name, schema in S.TABLES.items()
    }
    spec = (root / S.SPEC).read_text(encoding="utf-8") if S.SPEC in files else None
    bundle = Bundle(
        root,
        manifest,
        hashlib.sha256(text.encode("utf-8")).hexdigest(),
        tables[S.RUNS],
        tables[S.METRICS],
        tables[S.EPISODES],
        tables[S.PLAN],
        spec,
        sum(int(f["bytes"]) for f in files.values()) + len(text.encode("utf-8")),
    )
    _check_rows(bundle)
    return bundle


def _check_manifest(path: Path, manifest: Any) -> None:
    if not isinstance(manifest, dict) or manifest.get("format") != S.FORMAT:
        raise S.BundleError(f"{path}: not an {S.FORMAT} manifest")
    if manifest.get("version") != S.VERSION:
        raise S.BundleError(
            f"{path}: format version {manifest.get('version')!r}; this ablate reads {S.VERSION}"
        )
    study = manifest.get("study")
    if not isinstance(study, dict) or not isinstance(study.get("name"), str):
        raise S.BundleError(f"{path}: study: missing or without a name")
    if not isinstance(manifest.get("files"), dict):
        raise S.BundleError(f"{path}: files: missing")


def _check_file(root: Path, name: str, entry: Any) -> None:
    path = root / name
    if Path(name).is_absolute() or ".." in Path(name).parts:
        raise S.BundleError(f"{root / S.MANIFEST}: files: {name!r} is outside the bundle")
    if not isinstance(entry, dict) or not {"sha256", "bytes"} <= set(entry):
        raise S.BundleError(f"{root / S.MANIFEST}: files.{name}: needs sha256 and bytes")
    if not path.is_file():
        raise S.BundleError(f"{path}: missing (the manifest lists it)")
    size = path.stat().st_size
    if size != entry["bytes"]:
        why = "truncated" if size < entry["bytes"] else "longer than recorded"
        raise S.BundleError(f"{path}: {why}: {size} bytes, the manifest says {entry['bytes']}")
    digest = hashlib.sha256(path.read_bytes()).hexdigest()
    if digest != entry["sha256"]:
        raise S.BundleError(
            f"{path}: checksum mismatch: sha256 {digest[:16]}..., the manifest says "
            f"{str(entry['sha256'])[:16]}... (the file was changed after it was written)"
        )


def _read_table(path: Path, schema: pa.Schema, entry: dict[str, Any]) -> list[dict[str, Any]]:
    try:
        table = pq.read_table(path)
    except (OSError, pa.ArrowException) as e:
        raise S.BundleError(f"{path}: not a readable Parquet table: {e}") from None
    have = {f.name: f.type for f in table.schema}
    for f in schema:
        if f.name not in have:
            raise S.BundleError(f"{path}: column {f.name!r} missing")
        if have[f.name] != f.type:
            raise S.BundleError(f"{path}: column {f.name!r} is {have[f.name]}, expected {f.type}")
    extra = sorted(set(have) - set(schema.names))
    if extra:
        raise S.BundleError(f"{path}: unknown column(s) {', '.join(extra)}")
    if entry.get("rows") is not None and table.num_rows != entry["rows"]:
        raise S.BundleError(f"{path}: {table.num_rows} rows, the manifest says {entry['rows']}")
    rows = table.select(schema.names).to_pylist()
    for i, row in enumerate(rows):
        for f in schema:
            if not f.nullable and row[f.name] is None:
                raise S.BundleError(f"{path}: row {i}: {f.name} is empty")
    return rows


def _check_rows(bundle: Bundle) -> None:
    from core_policy.digest import sha256_of

    where = bundle.path / S.RUNS
    ids: set[str] = set()
    for i, row in enumerate(bundle.runs):
        bad = lambda what, i=i: S.BundleError(f"{where}: row {i}: {what}")  # noqa: E731
        if row["run_id"] in ids:
            raise bad(f"run_id {row['run_id']!r} appears twice")
        ids.add(row["run_id"])
        if row["kind"] not in S.KINDS:
            raise bad(f"kind {row['kind']!r} is not one of {', '.join(S.KINDS)}")
        if row["status"] not in S.STATUSES:
            raise bad(f"status {row['status']!r} is not one of {', '.join(S.STATUSES)}")
        if row["study"] != bundle.study:
            raise bad(f"study {row['study']!r}, the manifest's is {bundle.study!r}")
        try:
            tags = json.loads(row["tags_json"])
            config = None if row["config_json"] is None else json.loads(row["config_json"])
        except json.JSONDecodeError as e:
            raise bad(f"tags_json/config_json is not JSON: {e}") from None
        if not isinstance(tags, dict) or not all(isinstance(v, str) for v in tags.values()):
            raise bad("tags_json is not an object of strings")
        if config is not None and not isinstance(config, dict):
            raise bad("config_json is not an object")
        keyed = config is not None and S.SHA256.fullmatch(row["run_key"])
        if keyed and sha256_of(config) != row["run_key"]:
            raise bad(
                f"run_key {row['run_key'][:12]}... is not the sha256 of its config_json "
                f"({sha256_of(config)[:12]}...): the config was changed"
            )
    for name, rows in ((S.METRICS, bundle.metrics), (S.EPISODES, bundle.episodes)):
        for i, row in enumerate(rows):
            if row["run_id"] not in ids:
                raise S.BundleError(
                    f"{bundle.path / name}: row {i}: run_id {row['run_id']!r} is no run of {S.RUNS}"
                )


@dataclass
class BundleReader:
    """:class:`ablate.tracking.reader.StudyReader` over a checked bundle (read-only)."""

    bundle: Bundle
    _metrics: dict[str, list[MetricPoint]] = field(default_factory=dict)
    _episodes: dict[str, list[dict[str, Any]]] = field(default_factory=dict)

    def __post_init__(self) -> None:
        for m in self.bundle.metrics:
            point = MetricPoint(m["key"], m["step"], m["value"], m["timestamp"])
            self._metrics.setdefault(m["run_id"], []).append(point)
        for e in self.bundle.episodes:
            row = {k: v for k, v in e.items() if k != "run_id"}
            self._episodes.setdefault(e["run_id"], []).append(row)

    @classmethod
    def open(cls, path: str | Path) -> BundleReader:
        return cls(open_bundle(path))

    def source(self) -> Source:
        details = {"manifest_sha256": self.bundle.manifest_sha256, "bytes": self.bundle.size}
        return Source("records", str(self.bundle.path), details)

    def list_studies(self) -> list[str]:
        return [self.bundle.study]

    def study_info(self, study: str) -> StudyInfo:
        if study != self.bundle.study:
            raise UnknownStudyError(study, [self.bundle.study])
        s = self.bundle.manifest["study"]
        return StudyInfo(
            name=s["name"],
            parent_run_id=None,
            baseline=s.get("baseline"),
            method=s.get("method"),
            benchmark=s.get("benchmark"),
            checkpoint_rule=s.get("checkpoint_rule"),
            variant_order=list(s.get("variant_order") or []),
            reference_categories=dict(s.get("reference_categories") or {}),
            tags=dict(s.get("parent_tags") or {}),
        )

    def recorded_spec_text(self, info: StudyInfo) -> str | None:
        return self.bundle.spec_text

    def recorded_plan(self, info: StudyInfo) -> RecordedPlan | None:
        plan = self.bundle.manifest.get("plan")
        if plan is None:
            return None
        planned = [
            vocab.PlannedRun(p["variant"], p["axis"], p["task"], int(p["seed"]), p["run_key"])
            for p in self.bundle.plan
        ]
        return RecordedPlan(planned, list(plan.get("tasks") or []), str(plan["description"]))

    @cached_property
    def _records(self) -> list[vocab.RunRecord]:
        return [self._record(row) for row in self.bundle.runs]

    def runs(self, study: str) -> list[vocab.RunRecord]:
        self.study_info(study)
        return list(self._records)

    def _record(self, row: dict[str, Any]) -> vocab.RunRecord:
        history = self._metrics.get(row["run_id"], [])
        latest: dict[str, float] = {}
        for p in sorted(history, key=lambda p: (p.step, p.timestamp)):
            latest[p.key] = p.value

        def steps(key: str) -> dict[int, float]:
            points = sorted(
                (p for p in history if p.key == key), key=lambda p: (p.step, p.timestamp)
            )
            return {p.step: p.value for p in points}

        config = json.loads(row["config_json"]) if row["config_json"] else None
        return vocab.RunRecord(
            study=row["study"],
            variant=row["variant"],
            axis=row["axis"],
            task=row["task"],
            seed=int(row["seed"]),
            run_key=row["run_key"],
            status=row["status"],
            params=row["params"],
            evals=eval_points(row["task"], list(latest), steps),
            imported=bool(row["imported"]),
            mlflow_run_id=row["run_id"],
            artifact_uri=None,
            tags=json.loads(row["tags_json"]),
            metrics=latest,
            config=flatten(config) if config else {},
            start_time=row["start_time"],
            end_time=row["end_time"],
            name=row["name"],
        )

    def _row(self, record: vocab.RunRecord) -> dict[str, Any]:
        return next(r for r in self.bundle.runs if r["run_id"] == record.mlflow_run_id)

    def episode_outcomes(self, records: Iterable[vocab.RunRecord]) -> EpisodeOutcomes:
        out: EpisodeOutcomes = {}
        for rec in records:
            if rec.imported or not rec.evals or rec.mlflow_run_id is None:
                continue
            for row in self._episodes.get(rec.mlflow_run_id, []):
                key = (rec.mlflow_run_id, str(row["task"]), int(row["epoch"]))
                episode = (int(row["eval_seed"]), int(row["seed"]))
                out.setdefault(key, {}).setdefault(episode, bool(row["success"]))
        return out

    def episode_rows(self, record: vocab.RunRecord) -> Iterator[dict[str, Any]]:
        yield from (dict(r) for r in self._episodes.get(record.mlflow_run_id or "", []))

    def metric_history(self, record: vocab.RunRecord) -> list[MetricPoint]:
        return list(self._metrics.get(record.mlflow_run_id or "", []))

    def study_wall(self, info: StudyInfo) -> list[float]:
        return [float(v) for v in self.bundle.manifest["study"].get("wall_s") or []]

    def config(self, record: vocab.RunRecord) -> dict[str, Any] | None:
        text = self._row(record)["config_json"]
        return json.loads(text) if text else None

    def rollouts(self, record: vocab.RunRecord) -> list[str]:
        return list(self._row(record)["media"] or [])

    def extra_evals(self, study: str) -> list[Any]:
        return []  # `ablate eval` results stay in the store they were made in

    def checkpoint(self, record: vocab.RunRecord, dest: Path) -> Path | None:
        name = self._row(record)["checkpoint"]
        if not name:
            return None
        dest.mkdir(parents=True, exist_ok=True)
        target = dest / Path(name).name
        shutil.copyfile(self.bundle.path / name, target)
        return target

    def attach_report(self, info: StudyInfo, paths: Sequence[Path]) -> str | None:
        return None  # records are evidence, never written to by a report
