"""What the calibration times: the batches it builds are the ones the policy's encoder reads."""

from __future__ import annotations

import pytest

from ablate.design.calibrate import CALIBRATION_IMAGE_SIZE, predict_seconds
from core_policy.variants import ARCHITECTURE_VARIANTS, deep_merge
from tests.tiny import tiny_policy

pytestmark = pytest.mark.fast


def test_an_image_policy_is_timed_on_frames() -> None:
    """dp's encoder needs rendered frames: a calibration without them raised mid-`plan
    --design` (seen on specs/systems.yaml)."""
    from core_policy.variants import preset

    diff = deep_merge(ARCHITECTURE_VARIANTS["dp"], {"encoder": {"image_width": 4}})
    cfg = preset("cpu_small", deep_merge(tiny_policy(), diff))
    assert CALIBRATION_IMAGE_SIZE == 84
    assert predict_seconds(cfg, batch=1, threads=1) > 0
