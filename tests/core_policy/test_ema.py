"""LerpEMAModel is diffusers' EMAModel: the same averages and interchangeable state."""

from __future__ import annotations

import pytest
import torch
from diffusers.training_utils import EMAModel

from core_policy.ema import LerpEMAModel

pytestmark = pytest.mark.fast


def test_lerp_update_equals_diffusers_and_state_is_interchangeable() -> None:
    torch.manual_seed(0)
    params = [torch.nn.Parameter(torch.randn(5, 3)), torch.nn.Parameter(torch.randn(4))]
    frozen = torch.nn.Parameter(torch.randn(2), requires_grad=False)
    params.append(frozen)
    kwargs = {"decay": 0.999, "use_ema_warmup": True, "power": 0.75, "min_decay": 0.0}
    ours, theirs = LerpEMAModel(params, **kwargs), EMAModel(params, foreach=False, **kwargs)
    for _ in range(10):
        with torch.no_grad():
            for p in params:
                p.add_(torch.randn_like(p))
        ours.step(params)
        theirs.step(params)
    assert ours.cur_decay_value == theirs.cur_decay_value and ours.optimization_step == 10
    for s, t in zip(ours.shadow_params, theirs.shadow_params, strict=True):
        torch.testing.assert_close(s, t, rtol=1e-6, atol=1e-6)
    torch.testing.assert_close(ours.shadow_params[2], frozen.detach(), rtol=0, atol=0)
    moved = EMAModel(params)
    moved.load_state_dict(ours.state_dict())
    back = LerpEMAModel(params)
    back.load_state_dict(theirs.state_dict())
    assert moved.optimization_step == back.optimization_step == 10
