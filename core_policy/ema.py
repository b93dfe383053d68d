"""The EMA of diffusers' ``EMAModel`` (its decay schedule, warmup and state), updated with one
``lerp_`` per parameter, without importing ``diffusers.training_utils``.

Why not subclass ``EMAModel``: importing ``diffusers.training_utils`` imports diffusers' model
zoo (UNets, transformers, loaders, scipy.stats), about 1.9 s of CPU in every process that
trains: every Ray worker of every study. The EMA itself is the small part kept here: the
decay of ``EMAModel.get_decay`` and the state dict of ``EMAModel.state_dict``, so checkpoints
written by either load into the other. ``tests/core_policy/test_ema.py`` holds it to diffusers'
own ``EMAModel`` (the same decays, the same averages, state both ways); ``TrainStep`` with
``foreach_ema=False`` runs diffusers' class itself, the reference path.

The update: on the CPU ``torch._foreach_*`` has no fused kernel, and ``EMAModel``'s
``s -= (1 - decay) * (s - p)`` runs as two ops per parameter, one allocating a temporary.
``s.lerp_(p, 1 - decay)`` is the same update, s + (1 - decay) * (p - s), in one in-place op.
"""

from __future__ import annotations

import copy
from collections.abc import Iterable
from typing import Any

import torch


class LerpEMAModel:
    """Exponential moving average of parameters, with diffusers' warmup schedule."""

    def __init__(
        self,
        parameters: Iterable[torch.nn.Parameter],
        decay: float = 0.9999,
        min_decay: float = 0.0,
        update_after_step: int = 0,
        use_ema_warmup: bool = False,
        inv_gamma: float = 1.0,
        power: float = 2 / 3,
        foreach: bool = False,  # accepted for EMAModel's signature; the update is always lerp
    ) -> None:
        self.shadow_params = [p.clone().detach() for p in parameters]
        self.decay, self.min_decay = decay, min_decay
        self.update_after_step, self.use_ema_warmup = update_after_step, use_ema_warmup
        self.inv_gamma, self.power = inv_gamma, power
        self.optimization_step = 0
        self.cur_decay_value: float | None = None

    def get_decay(self, optimization_step: int) -> float:
        """``EMAModel.get_decay``: 0 for the first step, then the warmup curve, capped."""
        step = max(0, optimization_step - self.update_after_step - 1)
        if step <= 0:
            return 0.0
        if self.use_ema_warmup:
            value = 1 - (1 + step / self.inv_gamma) ** -self.power
        else:
            value = (1 + step) / (10 + step)
        return max(min(value, self.decay), self.min_decay)

    @torch.no_grad()
    def step(self, parameters: Iterable[torch.nn.Parameter]) -> None:
        parameters = list(parameters)
        self.optimization_step += 1
        decay = self.get_decay(self.optimization_step)
        self.cur_decay_value = decay
        pairs = list(zip(self.shadow_params, parameters, strict=True))
        frozen = [(s, p) for s, p in pairs if not p.requires_grad]
        trained = [(s, p) for s, p in pairs if p.requires_grad]
        if frozen:
            torch._foreach_copy_([s for s, _ in frozen], [p for _, p in frozen])
        if trained:
            torch._foreach_lerp_([s for s, _ in trained], [p for _, p in trained], 1.0 - decay)

    def copy_to(self, parameters: Iterable[torch.nn.Parameter]) -> None:
        """Write the averages into ``parameters`` (on their own device)."""
        for s, p in zip(self.shadow_params, parameters, strict=False):
            p.data.copy_(s.to(p.device).data)

    def to(self, device: Any = None, dtype: torch.dtype | None = None) -> None:
        """Move the averages (floating ones also to ``dtype``), as ``EMAModel.to``."""
        self.shadow_params = [
            p.to(device=device, dtype=dtype) if p.is_floating_point() else p.to(device=device)
            for p in self.shadow_params
        ]

    def state_dict(self) -> dict[str, Any]:
        """``EMAModel.state_dict``'s keys and values."""
        return {
            "decay": self.decay,
            "min_decay": self.min_decay,
            "optimization_step": self.optimization_step,
            "update_after_step": self.update_after_step,
            "use_ema_warmup": self.use_ema_warmup,
            "inv_gamma": self.inv_gamma,
            "power": self.power,
            "shadow_params": self.shadow_params,
        }

    def load_state_dict(self, state_dict: dict[str, Any]) -> None:
        """Load a state from either class; what it lacks keeps this object's value."""
        state = copy.deepcopy(state_dict)
        checks = {
            "decay": lambda v: isinstance(v, float | int) and 0.0 <= v <= 1.0,
            "min_decay": lambda v: isinstance(v, float),
            "optimization_step": lambda v: isinstance(v, int),
            "update_after_step": lambda v: isinstance(v, int),
            "use_ema_warmup": lambda v: isinstance(v, bool),
            "inv_gamma": lambda v: isinstance(v, float | int),
            "power": lambda v: isinstance(v, float | int),
        }
        for key, valid in checks.items():
            value = state.get(key, getattr(self, key))
            if not valid(value):
                raise ValueError(f"invalid EMA state {key}: {value!r}")
            setattr(self, key, value)
        shadow = state.get("shadow_params")
        if shadow is not None:
            if not isinstance(shadow, list) or not all(isinstance(p, torch.Tensor) for p in shadow):
                raise ValueError("EMA state shadow_params must be a list of tensors")
            self.shadow_params = shadow
