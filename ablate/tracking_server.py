"""A tracking store that is an MLflow tracking server (``http(s)://host:port``).

MLflow's client retries an unreachable server for minutes before it raises, with a traceback
that never names the URI; a study should instead fail in seconds with one line saying which
server it could not reach. Standard library only: the command line imports this module on
every invocation (through :mod:`ablate.workdir`). Its messages name the server through
:func:`ablate.redact.redact`: a URI's password never reaches a terminal or a log.
"""

from __future__ import annotations

import base64
import urllib.error
import urllib.parse
import urllib.request

from ablate.redact import redact


class TrackingServerError(RuntimeError):
    """The tracking URI names no reachable MLflow tracking server (a user-facing error)."""


def is_server_uri(uri: str) -> bool:
    """True for a tracking server (HTTP); False for a database or a local directory."""
    return uri.split("://", 1)[0].lower() in ("http", "https")


def check_reachable(uri: str, timeout_s: float = 10.0) -> None:
    """Raise :class:`TrackingServerError` unless ``uri`` answers MLflow's ``/health`` with OK.

    A server answering something else (a 404 from another web service on that port, a proxy's
    login page) is refused too: runs logged there would be lost.
    """
    shown = redact(uri)
    try:
        request = _health_request(uri)
    except ValueError as e:  # a port that is no number, a malformed host
        raise TrackingServerError(f"{shown} is not a valid URL: {redact(str(e))}") from None
    try:
        with urllib.request.urlopen(request, timeout=timeout_s) as response:
            body = response.read(64).decode(errors="replace").strip()
    except urllib.error.HTTPError as e:
        raise TrackingServerError(
            f"{shown} is not an MLflow tracking server (GET /health: HTTP {e.code})"
        ) from None
    except (urllib.error.URLError, OSError) as e:
        reason = getattr(e, "reason", e)
        raise TrackingServerError(
            f"cannot reach the MLflow tracking server at {shown}: {redact(str(reason))}"
        ) from None
    if body != "OK":
        raise TrackingServerError(
            f"{shown} is not an MLflow tracking server (GET /health answered {body[:40]!r})"
        )


def _health_request(uri: str) -> urllib.request.Request:
    """GET <uri>/health, with a URI's ``user:password@`` sent as basic auth as MLflow's client
    (requests) sends it: urllib would take the user info for part of the host, and put the
    password into its error message."""
    parts = urllib.parse.urlsplit(uri.rstrip("/") + "/health")
    headers = {}
    if parts.username is not None or parts.password is not None:
        user = urllib.parse.unquote(parts.username or "")
        password = urllib.parse.unquote(parts.password or "")
        token = base64.b64encode(f"{user}:{password}".encode()).decode("ascii")
        headers["Authorization"] = f"Basic {token}"
        host = parts.hostname or ""
        host = f"[{host}]" if ":" in host else host
        netloc = host if parts.port is None else f"{host}:{parts.port}"
        parts = parts._replace(netloc=netloc)
    return urllib.request.Request(urllib.parse.urlunsplit(parts), headers=headers)
