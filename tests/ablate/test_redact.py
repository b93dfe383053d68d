"""redact(): credentials out of URIs, query strings and command lines; and the tracking-server
check, which sends a URI's user info as basic auth and never prints its password."""

from __future__ import annotations

import base64
import http.server
import socket
import threading
from collections.abc import Iterator

import pytest

from ablate.redact import MASK, redact, redact_all
from ablate.tracking_server import TrackingServerError, check_reachable

pytestmark = pytest.mark.fast


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        ("postgresql://user:secret@127.0.0.1/db", "postgresql://user:***@127.0.0.1/db"),
        ("mysql+pymysql://u:p@ss:w@db:3306/x?ssl=1", "mysql+pymysql://u:***@db:3306/x?ssl=1"),
        ("https://ghp_secret@github.com/o/r.git", "https://***@github.com/o/r.git"),
        ("s3://AKIAEXAMPLE:secret@bucket/dir", "s3://AKIAEXAMPLE:***@bucket/dir"),
        (
            "https://b.s3.amazonaws.com/k?X-Amz-Date=1&X-Amz-Signature=secret&X-Amz-Security-Token=secret",
            "https://b.s3.amazonaws.com/k?X-Amz-Date=1&X-Amz-Signature=***&X-Amz-Security-Token=***",
        ),
        ("http://h:5000/?token=secret#x", "http://h:5000/?token=***#x"),
        (
            "https://x.blob.core.windows.net/c?sv=1&sig=secret",
            "https://x.blob.core.windows.net/c?sv=1&sig=***",
        ),
        ("host=db user=me password=secret dbname=x", "host=db user=me password=*** dbname=x"),
        ("AWS_SECRET_ACCESS_KEY=secret ablate run", "AWS_SECRET_ACCESS_KEY=*** ablate run"),
        ("ablate x --password=secret --api-key='sec ret'", "ablate x --password=*** --api-key=***"),
        ("https://maps.example/api?key=secret&q=1", "https://maps.example/api?key=***&q=1"),
        (  # a secret pair inside another pair's value (shlex-quoted, as command_line writes it)
            "ablate run --set 'benchmark.options.url=https://h/x?sig=secret'",
            "ablate run --set 'benchmark.options.url=https://h/x?sig=***'",
        ),
    ],
)
def test_credentials_are_redacted(text: str, expected: str) -> None:
    assert redact(text) == expected
    assert redact(expected) == expected  # idempotent: a redacted text stays as it is


@pytest.mark.parametrize(
    "text",
    [
        "sqlite:////home/me/.ablate/mlflow.db",
        "http://127.0.0.1:5000/#/compare-runs?runs=%5B%22a%22%5D&experiments=%5B%221%22%5D",
        "s3://bucket/dir",
        "ablate run specs/main.yaml --set train.epochs=3 --set policy.trend.offsets=[5,10]",
        "ablate report abl --checkpoint best_k_mean:2 run_key=abc signal=3",
        "mailto:me@example.org, me@example.org",
        "file:///tmp/x@y/z",
    ],
)
def test_text_without_credentials_is_unchanged(text: str) -> None:
    assert redact(text) == text


def test_redact_all_reaches_every_string() -> None:
    record = {
        "tracking_uri": "postgresql://u:secret@h/db",
        "environment": {"RAY_ADDRESS": "ray://u:secret@head:10001"},
        "commands": ["ablate run --tracking-uri postgresql://u:secret@h/db", None, 3],
    }
    out = redact_all(record)
    assert "secret" not in repr(out)
    assert out["commands"][1:] == [None, 3] and MASK in out["tracking_uri"]


@pytest.fixture
def health_server() -> Iterator[tuple[int, list[str | None]]]:
    """A /health endpoint answering OK on loopback (a thread); records the Authorization."""
    seen: list[str | None] = []

    class Handler(http.server.BaseHTTPRequestHandler):
        def do_GET(self) -> None:
            seen.append(self.headers.get("Authorization"))
            self.send_response(200 if self.path == "/health" else 404)
            self.end_headers()
            self.wfile.write(b"OK")

        def log_message(self, *args: object) -> None:
            pass

    server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), Handler)
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    try:
        yield server.server_address[1], seen
    finally:
        server.shutdown()
        server.server_close()


def test_a_servers_user_info_is_sent_as_basic_auth(health_server) -> None:
    port, seen = health_server
    check_reachable(f"http://alice:s%40cret@127.0.0.1:{port}/")
    (auth,) = seen
    assert auth is not None and base64.b64decode(auth.split()[1]) == b"alice:s@cret"
    check_reachable(f"http://127.0.0.1:{port}")
    assert seen[-1] is None


def _closed_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_unreachable_server_messages_never_hold_the_password() -> None:
    port = _closed_port()
    with pytest.raises(TrackingServerError) as e:
        check_reachable(f"http://alice:secret@127.0.0.1:{port}", timeout_s=2)
    assert f"http://alice:***@127.0.0.1:{port}" in str(e.value) and "secret" not in str(e.value)
    with pytest.raises(TrackingServerError) as e:
        check_reachable("http://alice:secret@127.0.0.1:notaport")
    assert "not a valid URL" in str(e.value) and "secret" not in str(e.value)
