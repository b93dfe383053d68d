"""diffusers' EMAModel with its update as one ``lerp_`` per parameter.

On the CPU ``torch._foreach_*`` has no fused kernel: diffusers' foreach update
``s -= (1 - decay) * (s - p)`` runs as two ops per parameter, one of them allocating a
temporary. ``s.lerp_(p, 1 - decay)`` is the same update, s + (1 - decay) * (p - s), in one
in-place op. Everything else (decay schedule, warmup, state_dict, copy_to) is EMAModel's, so
checkpoints written with either load into the other.
"""

from __future__ import annotations

from collections.abc import Iterable

import torch
from diffusers.training_utils import EMAModel


class LerpEMAModel(EMAModel):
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
