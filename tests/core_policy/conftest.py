from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest
import torch

from core_policy.config import PolicyConfig
from core_policy.synthetic import make_synthetic_dataset
from core_policy.variants import preset
from tests.tiny import tiny_policy

torch.set_num_threads(1)

# Smaller than cpu_small so every variant trains in a blink; same modules (tests/tiny.py).
TINY: dict[str, Any] = tiny_policy({"n_points": 32})


def tiny_config(diff: dict[str, Any] | None = None) -> PolicyConfig:
    from core_policy.variants import deep_merge

    return preset("cpu_small", deep_merge(TINY, diff or {}))


@pytest.fixture(scope="session")
def synthetic_zarr(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return make_synthetic_dataset(
        tmp_path_factory.mktemp("data") / "syn.zarr", n_episodes=3, length=30, n_points=32
    )
