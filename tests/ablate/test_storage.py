"""Storage URIs: what is accepted, the one-line errors for what is not, and file transfer."""

from __future__ import annotations

from pathlib import Path

import pytest

from ablate.storage import StorageError, Store, check_storage, fetch, join
from ablate.workdir import Workdir

pytestmark = [pytest.mark.s3, pytest.mark.ray, pytest.mark.sim]


def test_local_paths_are_made_absolute(tmp_path: Path, monkeypatch) -> None:
    monkeypatch.chdir(tmp_path)
    assert check_storage("state") == str(tmp_path / "state")
    assert check_storage(f"file://{tmp_path}/x/") == str(tmp_path / "x")
    assert join(str(tmp_path), "runs", "k") == str(tmp_path / "runs" / "k")
    assert join("s3://b/p/", "runs", "k") == "s3://b/p/runs/k"


@pytest.mark.parametrize(
    ("uri", "says"),
    [
        ("", "empty"),
        ("nosuch://b/p", "unknown scheme 'nosuch'"),
        ("gs://bucket/p", "gs:// has no run lease yet"),
        ("s3://", "no bucket named"),
    ],
)
def test_bad_storage_is_one_line_naming_it(uri: str, says: str) -> None:
    with pytest.raises(StorageError) as info:
        check_storage(uri)
    message = str(info.value)
    assert says in message and f"storage {uri!r}" in message and "\n" not in message


def test_a_file_is_not_a_storage_directory(tmp_path: Path) -> None:
    (tmp_path / "f").write_text("")
    with pytest.raises(StorageError, match="is not a directory"):
        check_storage(str(tmp_path / "f"))


def test_workdir_storage_defaults_to_the_work_directory(tmp_path: Path, monkeypatch) -> None:
    monkeypatch.delenv("ABLATE_STORAGE", raising=False)
    wd = Workdir.resolve(tmp_path / "wd")
    assert wd.storage == str(wd.root) and wd.run_location("k") == str(wd.run_dir("k"))
    monkeypatch.setenv("ABLATE_STORAGE", "s3://bucket/studies/")
    wd = Workdir.resolve(tmp_path / "wd")
    assert wd.run_location("k") == "s3://bucket/studies/runs/k"
    assert Workdir.resolve(tmp_path / "wd", storage="s3://other").storage == "s3://other"


def test_cli_names_a_bad_storage(tmp_path: Path, write_yaml) -> None:
    from typer.testing import CliRunner

    from ablate.cli import app
    from tests.ablate.conftest import tiny_study

    spec = write_yaml("s.yaml", tiny_study())
    args = ["run", str(spec), "--workdir", str(tmp_path / "wd"), "--storage", "gs://b/p"]
    out = CliRunner().invoke(app, args)
    assert out.exit_code == 2
    assert "error: storage 'gs://b/p': gs:// has no run lease yet" in out.output.replace("\n", " ")


def test_upload_download_and_fetch_through_s3(s3_server, tmp_path: Path) -> None:
    store = Store(s3_server.uri("t", "runs", "k"))
    src = tmp_path / "a.bin"
    src.write_bytes(b"checkpoint")
    assert not store.exists("latest.ckpt")
    assert not store.download("latest.ckpt", tmp_path / "missing")
    store.upload(src, "latest.ckpt")
    assert store.exists("latest.ckpt")
    assert store.download("latest.ckpt", tmp_path / "b.bin")
    assert (tmp_path / "b.bin").read_bytes() == b"checkpoint"
    got = fetch(store.url("latest.ckpt"), tmp_path / "dl")
    assert got is not None and got.read_bytes() == b"checkpoint"
    assert fetch(str(src), tmp_path) == src
    assert fetch(store.url("nothing"), tmp_path) is None


def test_run_state_names_the_checkpoint_core_policy_writes() -> None:
    from ablate.execution.run_state import CHECKPOINT
    from core_policy.checkpoint import CHECKPOINT_NAME

    assert CHECKPOINT == CHECKPOINT_NAME
