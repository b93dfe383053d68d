"""Storage URIs: what is accepted, the one-line errors for what is not, and file transfer."""

from __future__ import annotations

import http.client
import http.server
import threading
from pathlib import Path
from urllib.parse import urlparse

import pytest

from ablate.storage import (
    StorageError,
    Store,
    check_storage,
    fetch,
    join,
    probe_conditional_writes,
)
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


class _IgnoresConditions(http.server.BaseHTTPRequestHandler):
    """A proxy to moto that drops If-Match / If-None-Match: a store that does not honour them
    (as some S3-compatible stores do not)."""

    upstream = ""
    protocol_version = "HTTP/1.1"  # answers botocore's Expect: 100-continue

    def _forward(self) -> None:
        length = int(self.headers.get("Content-Length") or 0)
        body = self.rfile.read(length) if length else None
        dropped = {"if-match", "if-none-match", "expect"}
        headers = {k: v for k, v in self.headers.items() if k.lower() not in dropped}
        conn = http.client.HTTPConnection(urlparse(self.upstream).netloc, timeout=30)
        conn.request(self.command, self.path, body=body, headers=headers)
        reply = conn.getresponse()
        data = reply.read()
        conn.close()
        self.send_response(reply.status)
        for k, v in reply.getheaders():
            if k.lower() not in ("transfer-encoding", "content-length", "connection"):
                self.send_header(k, v)
        self.send_header("Content-Length", str(len(data)))
        self.end_headers()
        self.wfile.write(data)

    do_GET = do_PUT = do_HEAD = do_DELETE = do_POST = _forward

    def log_message(self, *args: object) -> None:
        return None


def test_a_store_must_honour_conditional_writes(s3_server, monkeypatch) -> None:
    import s3fs

    probe_conditional_writes(s3_server.uri("probe", "ok"))  # moto honours both
    handler = type("Proxy", (_IgnoresConditions,), {"upstream": s3_server.endpoint})
    proxy = http.server.ThreadingHTTPServer(("127.0.0.1", 0), handler)
    proxy.daemon_threads = True
    threading.Thread(target=proxy.serve_forever, daemon=True).start()
    monkeypatch.setenv("AWS_ENDPOINT_URL", f"http://127.0.0.1:{proxy.server_address[1]}")
    s3fs.S3FileSystem.clear_instance_cache()
    uri = s3_server.uri("probe", "ignored")
    try:
        with pytest.raises(StorageError) as info:
            probe_conditional_writes(uri)
        assert f"storage {uri!r}: the object store ignores If-None-Match on PUT" in str(info.value)
        assert not Store(uri).names("")  # the probe object is gone
    finally:
        proxy.shutdown()
        proxy.server_close()
        monkeypatch.undo()
        s3fs.S3FileSystem.clear_instance_cache()
