"""What each part of the policy does, measured at every evaluation (metrics only).

A success rate says whether a variant works; it cannot say why two variants come out level.
The mechanism probe reads the policy on a fixed set of demonstration windows and reports:

- ``gate/<site>``: the gated FiLM's openness at each gated site, sigmoid(W_g c + b_g) averaged
  over windows, timesteps and channels (``gate``: the mean over sites); near sigmoid(bias) the
  branch is as closed as it started;
- ``film_rel/<site>``: the size of the injection's change relative to the features it changes,
  ||y - x|| / ||x|| (gated FiLM and cross-attention sites alike; ``film_rel``: the mean);
- ``trend_effect``: how far the denoiser's output moves, relative to its size, when each
  window's guidance u_t is replaced by another window's (a fixed derangement): the one number
  that says whether the trend pathway reaches the actions at all, whatever route it takes;
- ``future_mse``: the trend head's own future-target error (for ``explicit_points`` this is the
  decoded-point error; for ``no_future_loss`` the head is untrained, so see the next);
- ``future_probe_r2``: R^2 of a ridge probe from z_t to the future targets, fit on half the
  windows and scored on the other half: does the latent encode the future, supervised or not;
- ``latency_ms``: the median wall time of one ``predict_action`` on one observation.

Nothing here changes a number of training or evaluation: the probe runs under no_grad on the
policy it is handed (the EMA weights), restores its train/eval mode, draws only from its own
generator (keyed by the run's seed) inside a forked global RNG, and is not part of any run key
(tests/ablate/execution/test_mechanism.py checks that the next training step is unchanged).
It lives beside the evaluator rather than in core_policy so that core_policy's numerics digest,
which tags every trained run, stays as it is.

The windows are demonstration windows (the training distribution: held-out windows do not
exist for scripted-expert data of one generator), the same rows for every variant of a seed.
"""

from __future__ import annotations

import copy
import statistics
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from core_policy.data import ReplayBuffer
from core_policy.streams import stream_seed
from core_policy.train import build_sampler
from core_policy.unet import ConditionalUnet1D, CrossAttention, GatedFiLM

__all__ = ["PROBE_WINDOWS", "MechanismProbe"]

PROBE_WINDOWS = 128  # windows per probe; half fit the ridge probe, half score it
_LATENCY_CALLS = 5
_RIDGE = 1e-3  # relative to the latent's mean variance


class MechanismProbe:
    """The mechanism metrics of one run's policy at one epoch (see the module docstring)."""

    def __init__(
        self, policy_cfg: Any, train_cfg: Any, dataset_path: str | Path, seed: int
    ) -> None:
        self.seed = int(seed)
        images = policy_cfg.encoder.observation == "image"
        buffer = ReplayBuffer.load(dataset_path, images=images)
        sampler = build_sampler(policy_cfg, train_cfg, buffer)
        rng = np.random.default_rng(stream_seed(self.seed, "mechanism/windows"))
        rows = np.sort(
            rng.choice(len(sampler), size=min(PROBE_WINDOWS, len(sampler)), replace=False)
        )
        self.batch = sampler.batch(rows)

    def __call__(self, policy: nn.Module) -> dict[str, float]:
        was_training = policy.training
        policy.eval()
        try:
            with torch.random.fork_rng(devices=[]), torch.no_grad():
                torch.manual_seed(stream_seed(self.seed, "mechanism/global"))
                out = self._measure(policy)
            out["latency_ms"] = _latency_ms(policy, self.batch)
            return out
        finally:
            policy.train(was_training)

    def _measure(self, policy: Any) -> dict[str, float]:
        device = next(policy.parameters()).device
        batch = _to(self.batch, device)
        enc = policy.encode(batch["obs"])
        gen = torch.Generator(device=device)
        gen.manual_seed(stream_seed(self.seed, "mechanism/noise"))
        backbone = policy.backbone
        out: dict[str, float] = {}
        noisy = t = None
        if isinstance(backbone, ConditionalUnet1D):
            action = policy.normalizer.normalize("action", batch["action"])  # (B, H, A)
            noise = torch.randn(action.shape, generator=gen, device=device, dtype=action.dtype)
            steps = backbone.noise_scheduler.config.num_train_timesteps
            t = torch.randint(0, steps, (len(action),), generator=gen, device=device)  # (B,)
            noisy = backbone.noise_scheduler.add_noise(action, noise, t)
            with _injection_taps(backbone) as taps:
                reference = _prediction(policy, enc, noisy, t)
            out |= taps.metrics()
        else:
            reference = _prediction(policy, enc, noisy, t)
        if enc.trend is not None and enc.z is not None and len(enc.z) > 1:
            moved = _prediction(policy, replace(enc, trend=enc.trend.roll(1, dims=0)), noisy, t)
            out["trend_effect"] = _relative(moved - reference, reference)
            out |= _future_metrics(policy, enc.z, batch["future"])
        return out


def _prediction(policy: Any, enc: Any, noisy: Any, t: Any) -> torch.Tensor:
    """The backbone's output for ``enc``: the UNet's denoising prediction (B, H, A) at
    (noisy, t), or another backbone's generated chunk (deterministic for ACT)."""
    backbone = policy.backbone
    cond = backbone.condition(enc, policy.fuse)
    if isinstance(backbone, ConditionalUnet1D):
        return backbone(noisy, t, cond.global_cond, cond.tokens)
    return backbone.generate(cond, None, None)


def _future_metrics(policy: Any, z: torch.Tensor, future: torch.Tensor) -> dict[str, float]:
    """The trend head's future-target MSE and a ridge probe's held-out R^2, z_t -> targets."""
    target = future.flatten(1).to(z.dtype)  # (B, 8K), the benchmark's own frame
    head = policy.trend.head
    out = {"future_mse": float(((head.predict(z.float()) - target) ** 2).mean())}
    half = len(z) // 2
    if half >= 2:
        x = torch.cat([z, torch.ones(len(z), 1, dtype=z.dtype, device=z.device)], dim=1)
        fit, test = slice(0, half), slice(half, None)
        gram = x[fit].T @ x[fit]
        ridge = _RIDGE * float(gram.diagonal().mean()) * torch.eye(len(gram), dtype=x.dtype)
        weights = torch.linalg.solve(gram + ridge.to(x.device), x[fit].T @ target[fit])
        residual = ((x[test] @ weights - target[test]) ** 2).sum()
        spread = ((target[test] - target[fit].mean(0)) ** 2).sum()
        out["future_probe_r2"] = float(1 - residual / spread) if float(spread) > 0 else 0.0
    return out


class _Taps:
    """Per injection site: the gate's mean and ||y - x|| / ||x||, from one forward pass."""

    def __init__(self) -> None:
        self.gate: dict[str, float] = {}
        self.change: dict[str, float] = {}

    def metrics(self) -> dict[str, float]:
        out = {f"gate/{k}": v for k, v in self.gate.items()}
        out |= {f"film_rel/{k}": v for k, v in self.change.items()}
        if self.gate:
            out["gate"] = statistics.fmean(self.gate.values())
        if self.change:
            out["film_rel"] = statistics.fmean(self.change.values())
        return out


@contextmanager
def _injection_taps(unet: ConditionalUnet1D) -> Iterator[_Taps]:
    """Wrap each injection site's ``run`` for the duration (instance attributes over the
    class method, removed afterwards), recording what it does to its input."""
    taps = _Taps()
    sites = [m for m in unet.modules() if isinstance(m, GatedFiLM | CrossAttention)]

    def tapped(module: nn.Module, original: Callable[..., torch.Tensor]) -> Callable[..., Any]:
        def run(x: torch.Tensor, condition: Any, tokens: torch.Tensor) -> torch.Tensor:
            y = original(x, condition, tokens)
            taps.change[module.cond_key] = _relative(y - x, x)
            if isinstance(module, GatedFiLM):
                taps.gate[module.cond_key] = float(condition[2].mean())  # gamma (B, C, 1)
            return y

        return run

    for module in sites:
        module.run = tapped(module, module.run)  # type: ignore[method-assign]
    try:
        yield taps
    finally:
        for module in sites:
            del module.run


def _relative(change: torch.Tensor, reference: torch.Tensor) -> float:
    size = float(reference.float().norm())
    return float(change.float().norm()) / size if size > 0 else 0.0


def _latency_ms(policy: Any, batch: dict[str, Any]) -> float:
    """Median wall milliseconds of ``predict_action`` on the first window alone.

    A policy whose backbone keeps per-episode state (ACT's temporal ensembling) is timed on a
    copy, with an episode key of its own, so that no evaluation episode sees the probe's calls.
    """
    device = next(policy.parameters()).device
    one = {k: v[:1].to(device) for k, v in batch["obs"].items()}
    episode = None
    if policy.wants_episode:
        policy = copy.deepcopy(policy)
        episode = torch.tensor([[-1, 0]], device=device)
    gen = torch.Generator(device=device)
    times = []
    for _ in range(_LATENCY_CALLS):
        gen.manual_seed(0)
        start = time.perf_counter()
        policy.predict_action(one, generator=gen, episode=episode)
        if device.type == "cuda":
            torch.cuda.synchronize(device)
        times.append(1000 * (time.perf_counter() - start))
    return statistics.median(times)


def _to(batch: dict[str, Any], device: torch.device) -> dict[str, Any]:
    return {k: _to(v, device) if isinstance(v, dict) else v.to(device) for k, v in batch.items()}
