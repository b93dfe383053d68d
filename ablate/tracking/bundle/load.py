"""`ablate import DIR`: run records into the current tracking store, so a study continues here.

What is imported, and why:

- A record's run key must be the key this code plans for its (variant, task, seed) under the
  bundle's own spec: a run key hashes the code version and the whole configuration, so a
  mismatch is a run of another code version or configuration. It is refused, one line naming
  both keys; ``keep_mismatched`` stores it anyway, tagged with the planned key: reports leave
  it out as another configuration, as they leave out an edited spec's older runs.
- Only FINISHED runs: an unfinished record (an interim report's) is left to `ablate run`.
- An imported run is an ordinary child run of the study (same tags, params, config.yaml,
  metric histories with their timestamps, per-evaluation episode tables, the checkpoint when
  the bundle carries one), plus the manifest's digest and folder: `ablate run` counts it as
  cached, `ablate report` as measured, and provenance says which runs came from which bundle.
- Importing twice equals once: a slot that already holds a FINISHED run of that key is left
  alone; a half-written earlier import of it (its driver was killed) is replaced.

Stage, then commit: the bundle is checked whole (:func:`ablate.tracking.bundle.read.open_bundle`)
and every decision is made before the first write; the writes happen under the study's lock
and lease, and a failure among them deletes what this import created.
"""

from __future__ import annotations

import json
import tempfile
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from ablate import vocab
from ablate.tracking.bundle import schema as S
from ablate.tracking.bundle.read import Bundle, BundleReader, open_bundle
from ablate.workdir import Workdir

TAG_PENDING = "ablate.records.pending"  # on a run while its import writes it


@dataclass
class ImportResult:
    study: str
    manifest_sha256: str
    imported: list[str] = field(default_factory=list)  # run names
    present: list[str] = field(default_factory=list)  # already in the store
    refused: list[str] = field(default_factory=list)  # one line each: why
    skipped: list[str] = field(default_factory=list)  # unfinished records, one line each
    parent_created: bool = False


@dataclass(frozen=True)
class _Decision:
    row: dict[str, Any]
    planned_key: str | None  # set when stored as another configuration (--keep-mismatched)


def planned_keys(bundle: Bundle) -> tuple[dict[tuple[str, str, int], str] | None, str]:
    """(variant, task, seed) -> the run key this code plans under the bundle's spec; None and
    why when it cannot be planned here."""
    if bundle.spec_text is None:
        return None, "the bundle records no spec"
    from ablate.plan.runs import plan
    from ablate.spec.errors import SpecError
    from ablate.spec.loading import load_recorded_spec

    try:
        spec = load_recorded_spec(bundle.spec_text, f"{bundle.path / S.SPEC}")
        runs = plan(spec)
    except SpecError as e:
        return None, f"its spec does not load or plan with this code ({e})"
    return {(r.variant, r.task, r.seed): r.run_key for r in runs}, ""


def decide(bundle: Bundle, existing: dict[tuple, str], keep_mismatched: bool, result: ImportResult):
    """What to write, before anything is written: (runs to import, references to import)."""
    keys, why = planned_keys(bundle)
    runs: list[_Decision] = []
    references: list[dict[str, Any]] = []
    for row in bundle.runs:
        name = row["name"] or f"{row['variant']}/{row['task']}/s{row['seed']}"
        if row["kind"] == vocab.KIND_REFERENCE:
            if ("reference", row["variant"], row["run_key"]) in existing:
                result.present.append(name)
            else:
                references.append(row)
            continue
        if row["status"] != "FINISHED":
            result.skipped.append(f"{name}: {row['status']} in the records, left to `ablate run`")
            continue
        slot = (row["variant"], row["task"], int(row["seed"]), row["run_key"])
        if existing.get(slot) == "FINISHED":
            result.present.append(name)
            continue
        planned = None if keys is None else keys.get(slot[:3])
        if planned == row["run_key"]:
            runs.append(_Decision(row, None))
            continue
        reason = (
            f"this code cannot plan it: {why}"
            if keys is None
            else f"this code plans no {name} for the bundle's spec"
            if planned is None
            else f"this code plans {planned[:12]}... (another code version or configuration)"
        )
        if keep_mismatched:
            runs.append(_Decision(row, planned or "none"))
            result.refused.append(
                f"{name}: records key {row['run_key'][:12]}...: {reason}; "
                f"kept as another configuration (--keep-mismatched)"
            )
        else:
            result.refused.append(f"{name}: records key {row['run_key'][:12]}...: {reason}")
    return runs, references


def import_bundle(
    workdir: Workdir,
    path: str | Path,
    keep_mismatched: bool = False,
    note: Callable[[str], None] = lambda line: None,
) -> ImportResult:
    """Import the bundle at ``path`` into ``workdir``'s tracking store (module docstring)."""
    from ablate.tracking.tracker import Tracker
    from ablate.workdir import study_lock

    bundle = open_bundle(path)
    reader = BundleReader(bundle)
    result = ImportResult(bundle.study, bundle.manifest_sha256)
    tracker = Tracker(workdir)
    with study_lock(workdir, bundle.study), tracker.hold(bundle.study):
        exp_id = tracker.experiment_id(bundle.study, create=True)
        assert exp_id is not None
        existing = _existing(tracker, exp_id)
        runs, references = decide(bundle, existing, keep_mismatched, result)
        if not runs and not references:
            return result
        writer = _Writer(tracker, exp_id, reader, bundle)
        try:
            parent_id, result.parent_created = writer.parent()
            for decision in runs:
                writer.run(decision, parent_id)
                result.imported.append(decision.row["name"] or decision.row["run_id"])
                note(f"imported {result.imported[-1]}")
            for row in references:
                writer.reference(row)
                result.imported.append(f"{row['variant']} (published)")
        except BaseException:
            writer.undo()
            raise
    return result


def _existing(tracker: Any, exp_id: str) -> dict[tuple, str]:
    """Slots the study holds: (variant, task, seed, key) -> status, and its references. A
    half-written import (tagged pending) is deleted here: the import writes it again."""
    out: dict[tuple, str] = {}
    for run in tracker._search([exp_id], ""):
        tags = run.data.tags
        if tags.get(TAG_PENDING) == "true":
            tracker.client.delete_run(run.info.run_id)
            continue
        if tags.get(vocab.TAG_KIND) == vocab.KIND_REFERENCE:
            out[("reference", tags.get(vocab.TAG_VARIANT), tags.get(vocab.TAG_RUN_KEY))] = (
                "FINISHED"
            )
        elif tags.get(vocab.TAG_KIND) == vocab.KIND_RUN:
            slot = (
                tags[vocab.TAG_VARIANT],
                tags[vocab.TAG_TASK],
                int(tags[vocab.TAG_SEED]),
                tags[vocab.TAG_RUN_KEY],
            )
            if out.get(slot) != "FINISHED":
                out[slot] = run.info.status
    return out


class _Writer:
    """The writes of one import, and their undo."""

    def __init__(self, tracker: Any, exp_id: str, reader: BundleReader, bundle: Bundle) -> None:
        self.tracker, self.client, self.exp_id = tracker, tracker.client, exp_id
        self.reader, self.bundle = reader, bundle
        self.created: list[str] = []
        self.origin = {
            vocab.TAG_RECORDS_MANIFEST: bundle.manifest_sha256,
            vocab.TAG_RECORDS_SOURCE: str(bundle.path),
        }

    def parent(self) -> tuple[str, bool]:
        """The study's parent run: the store's own, else one made from the bundle's."""
        from mlflow.entities import RunTag

        parents = self.tracker._search(
            [self.exp_id], f"tags.`{vocab.TAG_KIND}` = '{vocab.KIND_STUDY}'"
        )
        if parents:
            return parents[-1].info.run_id, False
        study = self.bundle.manifest["study"]
        tags = {
            **study.get("parent_tags", {}),
            vocab.TAG_KIND: vocab.KIND_STUDY,
            vocab.TAG_STUDY: self.bundle.study,
        }
        run = self.client.create_run(
            self.exp_id, run_name=self.bundle.study, tags={TAG_PENDING: "true"}
        )
        run_id = run.info.run_id
        self.created.append(run_id)
        self.client.log_batch(
            run_id, tags=[RunTag(k, v) for k, v in {**tags, **self.origin}.items()]
        )
        if self.bundle.spec_text is not None:
            self.client.log_text(run_id, self.bundle.spec_text, vocab.ARTIFACT_SPEC)
        for i, wall in enumerate(study.get("wall_s") or []):
            self.client.log_metric(
                run_id, vocab.METRIC_STUDY_WALL, float(wall), step=0, timestamp=i + 1
            )
        self.client.delete_tag(run_id, TAG_PENDING)
        self.client.set_terminated(run_id, "FINISHED")
        return run_id, True

    def run(self, decision: _Decision, parent_id: str) -> str:
        """A trained run: tags, params and config.yaml, metrics, episode tables, checkpoint."""
        from mlflow.entities import Param

        from ablate.tracking.reader import flatten
        from ablate.tracking.run_log import episode_tables

        row = decision.row
        extra = {"mlflow.parentRunId": parent_id}
        if decision.planned_key is not None:
            extra[vocab.TAG_RECORDS_PLANNED_KEY] = decision.planned_key
        run_id = self._open(row, extra)
        config = json.loads(row["config_json"]) if row["config_json"] else None
        if config is not None:
            params = [Param(k, v) for k, v in flatten(config).items()]
            for i in range(0, len(params), 100):
                self.client.log_batch(run_id, params=params[i : i + 100])
            text = yaml.safe_dump({"name": row["name"], **config}, sort_keys=False)
            self.client.log_text(run_id, text, vocab.ARTIFACT_CONFIG)
        rows = [e for e in self.bundle.episodes if e["run_id"] == row["run_id"]]
        for artifact, table in episode_tables(rows).items():
            self.client.log_text(run_id, json.dumps(table), artifact)
        if row["checkpoint"]:
            with tempfile.TemporaryDirectory() as tmp:
                target = Path(tmp) / "latest.ckpt"
                target.write_bytes((self.bundle.path / row["checkpoint"]).read_bytes())
                self.client.log_artifact(run_id, str(target), vocab.ARTIFACT_CHECKPOINT_DIR)
        return self._close(run_id, row)

    def reference(self, row: dict[str, Any]) -> str:
        """Published numbers: tags and metrics only."""
        return self._close(self._open(row, {}), row)

    def _open(self, row: dict[str, Any], extra: dict[str, str]) -> str:
        """The run, created pending with its original start time, its tags and its metrics."""
        from mlflow.entities import Metric, RunTag

        run = self.client.create_run(
            self.exp_id,
            start_time=row["start_time"],
            run_name=row["name"],
            tags={TAG_PENDING: "true"},
        )
        run_id = run.info.run_id
        self.created.append(run_id)
        tags = {**json.loads(row["tags_json"]), **self.origin, **extra}
        batch = [RunTag(k, v) for k, v in tags.items()]
        for i in range(0, len(batch), 900):
            self.client.log_batch(run_id, tags=batch[i : i + 900])
        points = [
            Metric(m["key"], m["value"], m["timestamp"], m["step"])
            for m in self.bundle.metrics
            if m["run_id"] == row["run_id"]
        ]
        for i in range(0, len(points), 900):
            self.client.log_batch(run_id, metrics=points[i : i + 900])
        return run_id

    def _close(self, run_id: str, row: dict[str, Any]) -> str:
        self.client.delete_tag(run_id, TAG_PENDING)
        self.client.set_terminated(run_id, "FINISHED", end_time=row["end_time"])
        return run_id

    def undo(self) -> None:
        """Delete every run this import created (an error or an interrupt mid-way)."""
        for run_id in self.created:
            try:
                self.client.delete_run(run_id)
            except Exception:  # the store itself may be what failed
                continue
