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


@pytest.mark.parametrize(
    "kwargs",
    [
        {"decay": 0.999, "use_ema_warmup": True, "power": 0.75},  # the training default
        {"decay": 0.9, "use_ema_warmup": False, "min_decay": 0.1},
        {"decay": 0.99, "use_ema_warmup": True, "inv_gamma": 2, "power": 1, "update_after_step": 3},
    ],
)
def test_decay_schedule_and_state_keys_are_diffusers(kwargs) -> None:
    params = [torch.nn.Parameter(torch.randn(3))]
    ours, theirs = LerpEMAModel(params, **kwargs), EMAModel(params, **kwargs)
    assert [ours.get_decay(s) for s in range(200)] == [theirs.get_decay(s) for s in range(200)]
    assert ours.state_dict().keys() == theirs.state_dict().keys()
    assert {k: v for k, v in ours.state_dict().items() if k != "shadow_params"} == {
        k: v for k, v in theirs.state_dict().items() if k != "shadow_params"
    }


def test_copy_to_move_and_bad_state() -> None:
    params = [torch.nn.Parameter(torch.randn(4)), torch.nn.Parameter(torch.randn(2, 2))]
    ema = LerpEMAModel(params, decay=0.5)
    with torch.no_grad():
        for p in params:
            p.add_(1.0)
    ema.step(params)  # the first step copies (decay 0)
    ema.step([p.detach() * 0 for p in params])
    target = [torch.nn.Parameter(torch.zeros_like(p)) for p in params]
    ema.copy_to(target)
    for t, s in zip(target, ema.shadow_params, strict=True):
        torch.testing.assert_close(t.data, s)
    ema.to(dtype=torch.float64)
    assert all(s.dtype == torch.float64 for s in ema.shadow_params)
    with pytest.raises(ValueError, match="decay"):
        ema.load_state_dict({"decay": 2.0})
    with pytest.raises(ValueError, match="shadow_params"):
        ema.load_state_dict({"shadow_params": (torch.zeros(1),)})
