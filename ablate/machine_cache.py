"""Where ablate keeps what it measured or built once per machine (a leaf module).

``$ABLATE_CACHE_DIR``, else ``$XDG_CACHE_HOME``, else ``~/.cache``, with ``ablate/`` under it:
parameter counts, throughput calibrations, the empty MLflow store that new work directories
copy. Everything in it is keyed by what it was derived from and can be deleted at any time.
"""

from __future__ import annotations

import os
from pathlib import Path


def cache_dir() -> Path:
    base = os.environ.get("ABLATE_CACHE_DIR") or os.environ.get("XDG_CACHE_HOME")
    return Path(base) / "ablate" if base else Path.home() / ".cache" / "ablate"
