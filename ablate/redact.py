"""Credentials out of everything ablate publishes: one function, :func:`redact`.

A tracking URI (``postgresql://user:secret@host/db``), a storage URI, a presigned URL
(``?X-Amz-Signature=...``) or a command line holding one of them ends up in places that are
shared: ``provenance.json`` next to a committed report, MLflow tags every reader of the store
sees, log lines and error messages pasted into issues, the command ``ablate ui`` prints. Each of
those writers passes its text through :func:`redact` first, so a secret typed once on a command
line or set in the environment is never copied into any of them.

What is redacted, and why it keeps the rest:

- the password of a URI's user info (``scheme://user:***@host``): the user and host still say
  which store it was; user info without a password (``scheme://***@host``), because a token is
  often passed as the user name (``https://<token>@host``);
- the value of any ``name=value`` whose name says it holds a secret (``password=``, ``token=``,
  ``X-Amz-Signature=``, ``AWS_SECRET_ACCESS_KEY=``, ``sig=``, ``api_key=``...), in a query
  string, a libpq connection string or free text.

Standard library only: leaf module (imported by the tracker, the report, the CLI and the
storage and tracking-server checks alike).
"""

from __future__ import annotations

import re
from typing import Any

MASK = "***"

# scheme://userinfo@ — userinfo ends at the last "@" before the host's path, query or space
# (a raw "@" in a password belongs to the password, as URL parsers read it).
_USERINFO = re.compile(
    r"(?P<scheme>\b[A-Za-z][A-Za-z0-9+.\-]*://)(?P<info>[^/\s?#@]*(?:@[^/\s?#@]*)*)@"
)
# name=value with the value up to the next separator of a query string, argv or prose. A
# leading ``--`` is part of the name (``--password=...``); a quoted value is taken whole. A
# lookahead, so that every candidate is seen, also one inside another's value
# (``--set url=https://h/x?X-Amz-Signature=...``).
_PAIR = re.compile(
    r"(?<![\w.\-])(?=(?P<name>-{0,2}[A-Za-z_][\w.\-]*)="
    r"(?P<value>'[^']*'|\"[^\"]*\"|[^&\s'\"#;,]+))"
)
# Words in a parameter name that mark its value as a secret.
_SECRET_WORDS = ("password", "passwd", "secret", "token", "signature", "credential", "apikey")
_SECRET_NAMES = {"key", "sig", "pwd", "pass", "auth", "authorization", "api_key", "access_key"}


def _is_secret_name(name: str) -> bool:
    """``X-Amz-Signature``, ``access_token``, ``AWS_SECRET_ACCESS_KEY``, ``sig``, ``password``:
    yes; ``run_key``, ``epochs``, ``policy.trend.offsets``: no."""
    lowered = name.lower()
    squashed = re.sub(r"[_.\-]", "", lowered)
    if any(word in squashed for word in _SECRET_WORDS):
        return True
    last = re.split(r"[.\-]", lowered)[-1]
    return lowered in _SECRET_NAMES or last in _SECRET_NAMES


def _userinfo(match: re.Match[str]) -> str:
    user, sep, _ = match["info"].partition(":")
    return f"{match['scheme']}{user}:{MASK}@" if sep else f"{match['scheme']}{MASK}@"


def _redact_pairs(text: str) -> str:
    """Mask the value of every secret-named ``name=value`` (outermost first, left to right)."""
    spans: list[tuple[int, int]] = []
    for match in _PAIR.finditer(text):
        start, end = match.span("value")
        if spans and start < spans[-1][1]:
            continue  # inside a value already masked
        if _is_secret_name(match["name"]) and match["value"] != MASK:
            spans.append((start, end))
    for start, end in reversed(spans):
        text = text[:start] + MASK + text[end:]
    return text


def redact(text: str) -> str:
    """``text`` (a URI, a command line, a message) with every credential replaced by ``***``.

    Idempotent, and text without credentials comes back unchanged::

        >>> redact("postgresql://user:secret@127.0.0.1/db")
        'postgresql://user:***@127.0.0.1/db'
        >>> redact("https://b.s3.amazonaws.com/k?X-Amz-Signature=abc&X-Amz-Date=1")
        'https://b.s3.amazonaws.com/k?X-Amz-Signature=***&X-Amz-Date=1'
    """
    if not isinstance(text, str) or not text:
        return text
    return _redact_pairs(_USERINFO.sub(_userinfo, text))


def redact_all(value: Any) -> Any:
    """:func:`redact` applied to every string in a JSON-like value (dict keys included), for a
    record such as provenance.json that is published whole."""
    if isinstance(value, str):
        return redact(value)
    if isinstance(value, dict):
        return {redact_all(k): redact_all(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [redact_all(v) for v in value]
    return value
