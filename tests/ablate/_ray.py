"""The suite's one local Ray (see tests/conftest.py): started on first use, reused after."""

from __future__ import annotations

from pathlib import Path


def ensure_ray(armory_path: Path) -> None:
    """Start the suite's Ray unless one is up, with the fault hook in every worker process.

    A test that needs a Ray of its own (a multi-node cluster) shuts this one down; the next
    test that needs it starts it again here. pytest's session cleanup shuts it down at the end.
    """
    import ray

    from ablate.execution.ray_init import init_ray
    from tests.ablate import faults

    if not ray.is_initialized():
        init_ray(None, runtime_env=faults.ray_runtime_env(armory_path))
