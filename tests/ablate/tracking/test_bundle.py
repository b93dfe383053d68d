"""Run records (ablate/tracking/bundle): export, read back, report from, import, refuse.

The studies are written into real sqlite MLflow stores by ablate's own Tracker from real plans
(real run keys, real evaluation seeds; no training), so every check runs against what a
trained study holds. Training itself is in tests/ablate/cli/test_records_roundtrip.py.
"""

from __future__ import annotations

import json
import re
import shutil
from pathlib import Path

import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from mlflow.tracking import MlflowClient
from typer.testing import CliRunner

from ablate import vocab
from ablate.cli import app
from ablate.plan.runs import plan
from ablate.report.build import ReportOptions, make_report, make_report_from
from ablate.spec.loading import load_spec
from ablate.tracking.bundle import schema as S
from ablate.tracking.bundle.load import import_bundle
from ablate.tracking.bundle.read import BundleReader, open_bundle
from ablate.tracking.export import export_study
from ablate.tracking.mlflow_reader import MlflowReader
from ablate.tracking.reference import import_reference
from ablate.workdir import Workdir
from tests.ablate._study_store import write_planned
from tests.ablate.conftest import tiny_study

TABLES = ("per_task.md", "per_task.csv", "summary.md", "summary.csv", "per_task.tex")
OPTIONS = ReportOptions(reps=100, formats=("md", "csv", "tex"))
runner = CliRunner()


@pytest.fixture(scope="module")
def study_a(tmp_path_factory):
    """(work directory A, spec path): a finished 4-run study with a published column."""
    root = tmp_path_factory.mktemp("records-a")
    spec_path = root / "tiny.yaml"
    spec_path.write_text(json.dumps(tiny_study(name="rec")))
    spec = load_spec(spec_path)
    wd = Workdir.resolve(root / "wd")
    write_planned(wd, spec, plan(spec), success=0.5)
    ref = root / "published.csv"
    ref.write_text("task,DP3*\ndrawer-open-v3,62.5\n")
    import_reference(wd.tracking_uri, "rec", ref, artifact_location=(wd.root / "ref").as_uri())
    return wd, spec_path


def _tables(folder: Path) -> dict[str, str]:
    return {name: (folder / name).read_text() for name in TABLES}


def test_export_writes_typed_tables_that_pandas_reads(study_a, tmp_path) -> None:
    wd, spec_path = study_a
    done = export_study(MlflowReader(wd.tracking_uri), str(spec_path), tmp_path / "rec")
    assert done.written.runs == 5 and done.unfinished == 0  # 4 trained + 1 published
    runs = pd.read_parquet(tmp_path / "rec" / S.RUNS)
    assert set(runs["kind"]) == {"run", "reference"}
    trained = runs[runs["kind"] == "run"]
    assert (trained["status"] == "FINISHED").all() and trained["params"].gt(0).all()
    assert sorted(trained["seed"]) == [0, 0, 1, 1] and "code_version" in trained  # no worker here
    from core_policy.digest import sha256_of

    for _, row in trained.iterrows():  # the recorded config is exactly what the key hashes
        assert sha256_of(json.loads(row["config_json"])) == row["run_key"]
    episodes = pd.read_parquet(tmp_path / "rec" / S.EPISODES)
    assert len(episodes) == 4 * 2 * 1  # runs x evaluations (epochs 2, 4) x episodes
    assert episodes["success"].dtype == bool
    assert pq.read_schema(tmp_path / "rec" / S.METRICS) == S.METRIC_SCHEMA
    manifest = json.loads((tmp_path / "rec" / S.MANIFEST).read_text())
    assert manifest["files"][S.EPISODES]["rows"] == len(episodes)
    assert manifest["study"]["baseline"] == "dp3" and manifest["plan"]["tasks"] == [
        "drawer-open-v3"
    ]
    again = export_study(MlflowReader(wd.tracking_uri), str(spec_path), tmp_path / "rec")
    assert again.written.manifest_sha256 == done.written.manifest_sha256  # deterministic bytes


def test_report_from_records_equals_the_report_from_the_store(study_a, tmp_path) -> None:
    wd, spec_path = study_a
    make_report(str(spec_path), wd.tracking_uri, tmp_path / "store", OPTIONS)
    store_prov = json.loads((tmp_path / "store" / "provenance.json").read_text())
    assert store_prov["records"]["runs"] == 5  # the evidence is written beside the tables
    make_report_from(tmp_path / "store" / "records", None, tmp_path / "again", OPTIONS)
    assert _tables(tmp_path / "again") == _tables(tmp_path / "store")
    prov = json.loads((tmp_path / "again" / "provenance.json").read_text())
    assert prov["read_from"]["kind"] == "records" and prov["tracking_uri"] is None
    assert prov["read_from"]["manifest_sha256"] == store_prov["records"]["manifest_sha256"]
    assert prov["run_keys"] == store_prov["run_keys"] and prov["status"] == store_prov["status"]
    # The records beside the recomputed report are the same bytes.
    a, b = (
        json.loads((d / "records" / S.MANIFEST).read_text())
        for d in (tmp_path / "store", tmp_path / "again")
    )
    assert a == b


def test_import_twice_equals_once_and_runs_count_as_cached(study_a, tmp_path) -> None:
    wd, spec_path = study_a
    export_study(MlflowReader(wd.tracking_uri), str(spec_path), tmp_path / "rec")
    b = Workdir.resolve(tmp_path / "b")
    first = import_bundle(b, tmp_path / "rec")
    assert len(first.imported) == 5 and first.parent_created and not first.refused
    second = import_bundle(b, tmp_path / "rec")
    assert second.imported == [] and len(second.present) == 5
    client = MlflowClient(b.tracking_uri)
    runs = client.search_runs([client.get_experiment_by_name("rec").experiment_id])
    assert len(runs) == 6  # 4 trained + 1 published + the study's parent, nothing twice
    trained = [r for r in runs if r.data.tags.get(vocab.TAG_KIND) == vocab.KIND_RUN]
    assert {r.data.tags[vocab.TAG_RECORDS_MANIFEST] for r in trained} == {first.manifest_sha256}
    from ablate.tracking.tracker import Tracker

    spec = load_spec(spec_path)
    assert set(Tracker(b).statuses("rec", plan(spec), live=False)) == {"finished"}
    make_report(str(spec_path), wd.tracking_uri, tmp_path / "ra", OPTIONS)
    make_report(str(spec_path), b.tracking_uri, tmp_path / "rb", OPTIONS)
    assert _tables(tmp_path / "ra") == _tables(tmp_path / "rb")
    prov = json.loads((tmp_path / "rb" / "provenance.json").read_text())
    assert prov["runs"]["imported_from_records"] == {first.manifest_sha256: 4}


def test_a_key_this_code_does_not_plan_is_refused_or_kept_apart(study_a, tmp_path) -> None:
    wd, spec_path = study_a
    export_study(MlflowReader(wd.tracking_uri), str(spec_path), tmp_path / "rec")
    # The bundle's spec now asks for another learning rate: this code plans other keys for it.
    spec_file = tmp_path / "rec" / S.SPEC
    spec_file.write_text(spec_file.read_text().replace("lr: 0.0001", "lr: 0.0003"))
    _fix_manifest(tmp_path / "rec", S.SPEC)
    b = Workdir.resolve(tmp_path / "b")
    result = import_bundle(b, tmp_path / "rec")
    assert len(result.refused) == 4 and result.imported == ["DP3* (published)"]
    line = result.refused[0]
    assert "records key" in line and "this code plans" in line and "another code version" in line
    kept = import_bundle(b, tmp_path / "rec", keep_mismatched=True)
    assert len(kept.imported) == 4
    rep = tmp_path / "rb"
    make_report("rec", b.tracking_uri, rep, OPTIONS)  # the recorded spec: the lr 3e-4 plan
    prov = json.loads((rep / "provenance.json").read_text())
    assert prov["run_keys"] == [] and prov["left_out_runs"]["count"] == 4  # kept apart


def _fix_manifest(folder: Path, name: str) -> None:
    """Re-stamp one file's checksum, as if the bundle had been written that way."""
    import hashlib

    manifest = json.loads((folder / S.MANIFEST).read_text())
    data = (folder / name).read_bytes()
    manifest["files"][name].update(sha256=hashlib.sha256(data).hexdigest(), bytes=len(data))
    (folder / S.MANIFEST).write_text(json.dumps(manifest))


def _rewrite_runs(folder: Path, change) -> None:
    table = pq.read_table(folder / S.RUNS).to_pylist()
    change(table)
    pq.write_table(pa.Table.from_pylist(table, schema=S.RUN_SCHEMA), folder / S.RUNS)
    _fix_manifest(folder, S.RUNS)


@pytest.mark.parametrize(
    ("damage", "message"),
    [
        ("flip", "episodes.parquet: checksum mismatch"),
        ("truncate", "episodes.parquet: truncated"),
        ("delete", "metrics.parquet: missing (the manifest lists it)"),
        ("status", "runs.parquet: row 0: status 'DONE' is not one of"),
        ("config", "runs.parquet: row 0: run_key"),
        ("orphan", "episodes.parquet: row 0: run_id 'nope' is no run"),
        ("manifest", "manifest.json: cannot be read"),
    ],
)
def test_a_damaged_bundle_is_refused_whole_naming_file_and_row(
    study_a, tmp_path, damage, message
) -> None:
    wd, spec_path = study_a
    folder = tmp_path / "rec"
    export_study(MlflowReader(wd.tracking_uri), str(spec_path), folder)
    if damage == "flip":
        data = bytearray((folder / S.EPISODES).read_bytes())
        data[len(data) // 2] ^= 0xFF
        (folder / S.EPISODES).write_bytes(bytes(data))
    elif damage == "truncate":
        data = (folder / S.EPISODES).read_bytes()
        (folder / S.EPISODES).write_bytes(data[: len(data) // 2])
    elif damage == "delete":
        (folder / S.METRICS).unlink()
    elif damage == "status":
        _rewrite_runs(folder, lambda rows: rows[0].update(status="DONE"))
    elif damage == "config":
        _rewrite_runs(folder, lambda rows: rows[0].update(
            config_json=rows[0]["config_json"].replace('"epochs":4', '"epochs":5')))  # fmt: skip
    elif damage == "orphan":
        rows = pq.read_table(folder / S.EPISODES).to_pylist()
        rows[0]["run_id"] = "nope"
        pq.write_table(pa.Table.from_pylist(rows, schema=S.EPISODE_SCHEMA), folder / S.EPISODES)
        _fix_manifest(folder, S.EPISODES)
    elif damage == "manifest":
        (folder / S.MANIFEST).write_text("{not json")
    with pytest.raises(S.BundleError, match=re.escape(message)):
        open_bundle(folder)
    # The command line: exit 2, one line, and the store it would have written stays unmade.
    target = tmp_path / "b"
    result = runner.invoke(app, ["import", str(folder), "--workdir", str(target)])
    assert result.exit_code == 2, result.output
    text = result.output + (result.stderr or "")
    assert "Traceback" not in text and message.split(":")[0] in text
    assert not (target / "mlflow.db").exists()
    bad = runner.invoke(app, ["report", "--from", str(folder), "--out", str(tmp_path / "r")])
    assert bad.exit_code == 2 and not (tmp_path / "r").exists()


def test_export_and_import_commands(study_a, tmp_path) -> None:
    wd, spec_path = study_a
    out = tmp_path / "rec"
    res = runner.invoke(
        app, ["export", str(spec_path), "--workdir", str(wd.root), "--out", str(out)]
    )
    assert res.exit_code == 0, res.output
    assert "exported 5 run(s) of study rec" in res.output
    assert BundleReader.open(out).list_studies() == ["rec"]
    res = runner.invoke(app, ["import", str(out), "--workdir", str(tmp_path / "b")])
    assert res.exit_code == 0 and "5 run(s) imported" in res.output
    res = runner.invoke(app, ["import", str(out), "--workdir", str(tmp_path / "b")])
    assert res.exit_code == 0 and "0 run(s) imported, 5 already in the store" in res.output
    # A folder that is not a bundle is never replaced by an export.
    (tmp_path / "mine").mkdir()
    (tmp_path / "mine" / "notes.txt").write_text("keep me")
    res = runner.invoke(
        app, ["export", "rec", "--workdir", str(wd.root), "--out", str(tmp_path / "mine")]
    )
    assert res.exit_code == 2 and "is not a records bundle" in res.output
    assert (tmp_path / "mine" / "notes.txt").read_text() == "keep me"
    shutil.rmtree(tmp_path / "mine")
    res = runner.invoke(app, ["export", "--workdir", str(tmp_path / "empty")])
    assert res.exit_code == 2 and "no tracking store" in res.output
