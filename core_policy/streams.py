"""Common random numbers within a seed: every random draw of training keyed by its purpose.

An ablation compares variants trained from the same seed. The comparison is sharpest when they
share every random number they can: a Δ then measures the variant, not two independent draws
of luck (a randomized-block design, seed = block). So nothing in training draws from one shared
stream whose position depends on what else a variant has:

- **initial weights** (:func:`init_parameters`): each module's parameters are drawn again from a
  generator keyed by (run seed, the module's path in the model), so a module that two variants
  share (the point encoder, a UNet block) starts identical whatever else either adds or drops;
- **each training step** (:class:`StepDraws`): the diffusion noise and timesteps, the trend
  pathway's own noise and timesteps, ACT's style sample each come from a generator keyed by
  (run seed, purpose, step), and dropout from the global stream seeded the same way;
- **data order** is keyed by (seed, epoch) (core_policy.train) and **evaluation** by (episode
  seed, step) (core_policy.evaluate), as before.

Keyed by the step index, nothing of it is state: a resumed run draws exactly what an
uninterrupted one does. Called without draws (``compute_loss(batch)``), the policy draws from
torch's global stream as any module does.
"""

from __future__ import annotations

import hashlib
from collections.abc import Iterator

import torch
from torch import nn

# Purposes of a training step's draws; each its own stream.
DIFFUSION_NOISE = "diffusion/noise"
DIFFUSION_TIMESTEPS = "diffusion/timesteps"
TREND_NOISE = "trend/noise"
TREND_TIMESTEPS = "trend/timesteps"
ACT_STYLE = "act/style"
DROPOUT = "dropout"
INIT = "init"


def stream_seed(seed: int, purpose: str, *keys: object) -> int:
    """A 63-bit seed for ``(seed, purpose, keys...)``: distinct purposes never share a stream."""
    text = "\0".join([str(int(seed)), purpose, *map(str, keys)])
    return int.from_bytes(hashlib.sha256(text.encode()).digest()[:8], "little") >> 1


class StepDraws:
    """The random numbers of one training step (see the module docstring)."""

    def __init__(self, seed: int, step: int) -> None:
        self.seed, self.step = int(seed), int(step)
        self._generators: dict[tuple[str, str], torch.Generator] = {}

    def generator(self, purpose: str, device: torch.device | str) -> torch.Generator:
        device = torch.device(device)
        key = (purpose, str(device))
        if key not in self._generators:
            gen = torch.Generator(device=device)
            gen.manual_seed(stream_seed(self.seed, purpose, self.step))
            self._generators[key] = gen
        return self._generators[key]

    def normal_like(self, x: torch.Tensor, purpose: str) -> torch.Tensor:
        gen = self.generator(purpose, x.device)
        return torch.randn(x.shape, generator=gen, device=x.device, dtype=x.dtype)

    def integers(self, high: int, n: int, device: torch.device | str, purpose: str) -> torch.Tensor:
        gen = self.generator(purpose, device)
        return torch.randint(0, high, (n,), generator=gen, device=device)

    def seed_dropout(self) -> None:
        """Dropout draws from torch's global stream (nn.Dropout takes no generator): seed it
        for this step, so that two variants with the same modules drop the same units."""
        torch.manual_seed(stream_seed(self.seed, DROPOUT, self.step))


def normal_like(x: torch.Tensor, draws: StepDraws | None, purpose: str) -> torch.Tensor:
    """N(0, 1) shaped like ``x``: from ``purpose``'s stream, or torch's global one."""
    return torch.randn_like(x) if draws is None else draws.normal_like(x, purpose)


def integers(
    high: int, n: int, device: torch.device | str, draws: StepDraws | None, purpose: str
) -> torch.Tensor:
    """``n`` integers in [0, high): from ``purpose``'s stream, or torch's global one."""
    if draws is None:
        return torch.randint(0, high, (n,), device=device)
    return draws.integers(high, n, device, purpose)


def _own_reset(module: nn.Module):
    """The module's own (re)initialisation, if its class defines one."""
    for name in ("reset_parameters", "_reset_parameters"):
        method = getattr(module, name, None)
        if callable(method):
            return method
    return None


def _post_order(module: nn.Module, prefix: str = "") -> Iterator[tuple[str, nn.Module]]:
    """(path, module), children before their parent: a parent's reset (zeroing a branch, a
    gate's bias) is applied over its children's."""
    for name, child in module.named_children():
        yield from _post_order(child, f"{prefix}.{name}" if prefix else name)
    yield prefix, module


@torch.no_grad()
def init_parameters(model: nn.Module, seed: int) -> nn.Module:
    """Draw every parameter again, each module from a generator keyed by (seed, its path).

    Every module that owns parameters defines ``reset_parameters`` (torch's layers do; ours
    that set their own initial values, the zero-initialised FiLM and attention branches and
    ACT's learned tokens, define it too), and tests/core_policy/test_streams.py checks that no
    parameter keeps a value drawn at construction. The global RNG is left as it was.
    """
    state = torch.random.get_rng_state()
    try:
        for path, module in _post_order(model):
            reset = _own_reset(module)
            if reset is None:
                continue
            torch.manual_seed(stream_seed(seed, INIT, path or "<root>"))
            reset()
    finally:
        torch.random.set_rng_state(state)
    return model
