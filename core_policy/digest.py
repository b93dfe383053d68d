"""Content digests: sha256 of canonical JSON (sorted keys, no whitespace, no NaN, JSON types only).

One definition for every digest the project computes (dataset digests here, run keys and
imported-reference identities in ablate), so that equal content always gives equal bytes and
a value JSON cannot represent exactly is an error instead of a silent ``str()``.
"""

from __future__ import annotations

import hashlib
import json
from typing import Any


def canonical_json(obj: Any) -> str:
    """Stable JSON: sorted keys, no whitespace, ASCII, NaN refused."""
    return json.dumps(
        obj, sort_keys=True, separators=(",", ":"), ensure_ascii=True, allow_nan=False
    )


def sha256_of(obj: Any) -> str:
    """sha256 hex of the canonical JSON of ``obj``."""
    return hashlib.sha256(canonical_json(obj).encode()).hexdigest()
