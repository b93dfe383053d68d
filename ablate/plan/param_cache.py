"""Parameter counts without importing torch on every `ablate plan`: a small on-disk cache.

Counting builds the policy on torch's meta device, which is cheap, but importing torch and
diffusers costs seconds on every command. Counts are cached per machine
(``ablate.machine_cache``), keyed by the policy config and the numerics digest of core_policy
(every module, backbones included), so an edited model never reads a stale count. Writes
are atomic (temp file + rename); an unreadable cache is rebuilt, never trusted.
"""

from __future__ import annotations

import hashlib
import json
import os
import tempfile
from pathlib import Path

from ablate.code_identity import numerics_digest
from ablate.machine_cache import cache_dir


def _path() -> Path:
    return cache_dir() / f"params-{numerics_digest()}.json"


def _read() -> dict[str, int]:
    try:
        data = json.loads(_path().read_text())
    except (OSError, ValueError):
        return {}
    return {k: int(v) for k, v in data.items()} if isinstance(data, dict) else {}


def _write(table: dict[str, int]) -> None:
    path = _path()
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=".params-")
        with os.fdopen(fd, "w") as f:
            json.dump(table, f, sort_keys=True)
        os.replace(tmp, path)
    except OSError:  # a read-only home: counting still works, just without the cache
        pass


def cached_param_count(policy_json: str) -> int:
    """Total trainable parameters of the policy config (JSON), from the cache or counted."""
    key = hashlib.sha256(policy_json.encode()).hexdigest()
    table = _read()
    if key not in table:
        from core_policy.config import PolicyConfig
        from core_policy.params import param_counts

        table[key] = int(param_counts(PolicyConfig.model_validate_json(policy_json))["total"])
        _write({**_read(), key: table[key]})
    return table[key]
