"""Action generators as plug-ins of the one policy: a small protocol and a registry.

MTGPolicy (core_policy.policy) knows no backbone. It encodes the observation window with the
parts every backbone shares (normalizer, DP3's frame encoder, task embedding, trend pathway) into
an ``Encoded``, and hands that to the backbone ``cfg.backbone`` names in ``BACKBONES``:

    encode (policy) -> condition -> training_loss | generate -> executable

A backbone is a ``PolicyBackbone`` module built as ``Backbone(cfg, frame_dim, task_dim)`` and
says:

- ``trend_hook(cfg, frame_dim)``: how u_t enters *ahead* of the backbone, if it does. The UNet's
  hook is F_fuse, early fusion of u_t into every frame feature (h_i = F_fuse([f_P; f_q; u_t]),
  so its own FiLM layers are DP3's unchanged); ACT has none, since u_t is one extra condition
  token, projected inside the backbone (``act.trend_proj``) from ``Encoded.trend``.
- ``condition(enc, hook)``: its condition for one window, computed once per call (the UNet's is
  shared by every denoising step).
- ``training_loss(cond, action, draws)``: its loss and named loss terms (metrics), its random
  numbers from ``draws`` (core_policy.streams; None: torch's global stream); the policy adds the
  trend pathway's future-target loss, the same for every backbone.
- ``generate(cond, generator, noise)``: a chunk of H normalized actions (B, H, A).
- ``executable(actions, episode)``: which of the chunk's actions (env units) to execute.
- ``wants_episode`` and ``param_counts`` (for ``python -m core_policy.params``).

Where modules live is fixed by finished runs and their checkpoints, not by taste. The policy
registers the hook as ``policy.fuse`` and the backbone as ``policy.<registry name>`` (``unet``,
``act``), at the positions the pre-registry policy built them (fuse right after the trend pathway,
before the task embedding; the backbone last). So every variant keeps its state_dict keys, the
RNG draws of its initialisation and its ``parameters()`` order (AdamW, gradient clipping and EMA
iterate it; checkpoints index optimizer state by it), and each backbone keeps its RNG call order
(the UNet: randn_like, then randint). bench/refactor_identity.py checks all of it bit for bit
against the pre-refactor code; tests/core_policy/test_pins.py pins a cheap part of it.

A third backbone: subclass PolicyBackbone (taking ``(cfg, frame_dim, task_dim)``), decorate it
with ``@register("name")``, and add the name to ``core_policy.config.Backbone`` (plus its own
config block); MTGPolicy and core_policy.params need no change.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, NamedTuple

import torch
import torch.nn.functional as F
from diffusers import DDIMScheduler
from torch import nn

from core_policy.act import ACTBackbone, TemporalEnsembler
from core_policy.config import PolicyConfig
from core_policy.streams import (
    DIFFUSION_NOISE,
    DIFFUSION_TIMESTEPS,
    StepDraws,
    integers,
    normal_like,
)
from core_policy.unet import ConditionalUnet1D, CrossAttention, GatedFiLM


@dataclass(frozen=True)
class Encoded:
    """What the shared encoders give every backbone for one observation window."""

    frames: torch.Tensor  # (B, N, d): per-frame [f_P; f_q]
    state: torch.Tensor  # (B, N, D_s): normalized states
    task: torch.Tensor | None  # (B, te): task embedding (mixed training), else None
    z: torch.Tensor | None  # (B, latent): z_t, None without the trend pathway
    trend: torch.Tensor | None  # (B, psi_dim): u_t = psi(z_t), None without the trend pathway


def n_params(module: nn.Module | None) -> int:
    return 0 if module is None else sum(p.numel() for p in module.parameters())


class PolicyBackbone(nn.Module):
    """The protocol (module docstring); subclasses implement the methods that raise here.

    Subclasses set ``self.horizon`` (the policy's HorizonConfig): the default ``executable`` is
    the receding-horizon slice every backbone shares unless it says otherwise.
    """

    horizon: Any  # core_policy.config.HorizonConfig

    @classmethod
    def trend_hook(cls, cfg: PolicyConfig, frame_dim: int) -> nn.Module | None:
        """The module through which u_t enters ahead of the backbone (registered as
        ``policy.fuse``); None where it enters inside the backbone or there is no trend."""
        return None

    @classmethod
    def param_counts(cls, module: nn.Module | None) -> tuple[dict[str, int], dict[str, int]]:
        """(counts every policy reports, 0 when this backbone is not built; counts reported
        only when it is), for core_policy.params."""
        raise NotImplementedError

    @property
    def wants_episode(self) -> bool:
        """True when ``executable`` needs the evaluator's (episode seed, step) keys."""
        return False

    def condition(self, enc: Encoded, hook: nn.Module | None) -> Any:
        """This backbone's condition for one window; ``hook``: ``policy.fuse``."""
        raise NotImplementedError

    def training_loss(
        self, cond: Any, action: torch.Tensor, draws: StepDraws | None = None
    ) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        """(loss, named terms) for ``action`` (B, H, A), normalized; random numbers from
        ``draws``, one stream per purpose (None: torch's global stream)."""
        raise NotImplementedError

    def generate(
        self, cond: Any, generator: torch.Generator | None, noise: torch.Tensor | None
    ) -> torch.Tensor:
        """A chunk of H normalized actions (B, H, A)."""
        raise NotImplementedError

    def executable(self, actions: torch.Tensor, episode: torch.Tensor | None) -> torch.Tensor:
        """actions (B, H, A), env units -> the n_a executed from index N-1, (B, n_a, A)."""
        start = self.horizon.n_obs - 1
        return actions[:, start : start + self.horizon.n_action]


BACKBONES: dict[str, type[PolicyBackbone]] = {}


def register(name: str):
    """Class decorator: make ``name`` (also the policy attribute it is registered as) a backbone."""

    def add(cls: type[PolicyBackbone]) -> type[PolicyBackbone]:
        if not name.isidentifier() or name in BACKBONES:
            raise ValueError(f"backbone name {name!r} is not a fresh identifier")
        BACKBONES[name] = cls
        return cls

    return add


def backbone_class(name: str) -> type[PolicyBackbone]:
    try:
        return BACKBONES[name]
    except KeyError:
        raise KeyError(f"unknown backbone {name!r}; registered: {sorted(BACKBONES)}") from None


# --- UNet (DP3) ---------------------------------------------------------------------------------
def make_scheduler(cfg: PolicyConfig) -> DDIMScheduler:
    d = cfg.diffusion
    return DDIMScheduler(
        num_train_timesteps=d.train_steps,
        beta_schedule=d.beta_schedule,
        clip_sample=d.clip_sample,
        prediction_type=d.prediction_type,
        set_alpha_to_one=True,
        steps_offset=0,
    )


class EarlyFusion(nn.Linear):
    """F_fuse: h_i = W [f_P; f_q; u_t] + b for every frame i, the same width as [f_P; f_q].

    A plain ``nn.Linear`` (same init, state_dict keys ``fuse.weight`` / ``fuse.bias``)."""

    def __init__(self, frame_dim: int, trend_dim: int) -> None:
        super().__init__(frame_dim + trend_dim, frame_dim)

    def fuse(self, frames: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        # frames: (B, N, d), u: (B, psi_dim), shared by every frame -> h: (B, N, d)
        u = u.unsqueeze(1).expand(-1, frames.shape[1], -1)
        return self(torch.cat([frames, u], dim=-1))


class UNetCondition(NamedTuple):
    global_cond: torch.Tensor  # (B, N * d + te): [h_1; ...; h_N; task]
    tokens: torch.Tensor  # (B, N, d): the frames h_i (cross-attention's keys and values)


@register("unet")
class UNetBackbone(ConditionalUnet1D, PolicyBackbone):
    """DP3's ConditionalUnet1D, trained by denoising and sampled by DDIM.

    Condition: [h_1; ...; h_N; task embedding]; the trend enters through F_fuse (``trend_hook``)
    and, per ``trend.injection``, the UNet's extra branch (gated FiLM or cross-attention).
    """

    def __init__(self, cfg: PolicyConfig, frame_dim: int, task_dim: int) -> None:
        t = cfg.trend
        super().__init__(
            cfg.action_dim,
            cfg.horizon.n_obs * frame_dim + task_dim,
            cfg.unet,
            injection=t.injection if t.enabled else "none",
            gate_bias=t.gate_bias,
            token_dim=frame_dim,
            attn_heads=t.attn_heads,
        )
        self.policy_cfg = cfg
        self.horizon = cfg.horizon
        self.noise_scheduler = make_scheduler(cfg)  # training's add_noise (stateless)

    @classmethod
    def trend_hook(cls, cfg: PolicyConfig, frame_dim: int) -> nn.Module | None:
        return EarlyFusion(frame_dim, cfg.trend.psi_dim) if cfg.trend.enabled else None

    @classmethod
    def param_counts(cls, module: nn.Module | None) -> tuple[dict[str, int], dict[str, int]]:
        branches = () if module is None else module.modules()
        injection = sum(n_params(m) for m in branches if isinstance(m, GatedFiLM | CrossAttention))
        return {"unet_backbone": n_params(module) - injection, "injection": injection}, {}

    def condition(self, enc: Encoded, hook: nn.Module | None) -> UNetCondition:
        frames = enc.frames
        if enc.trend is not None:
            if not isinstance(hook, EarlyFusion):
                raise TypeError(f"the UNet's trend hook is EarlyFusion (policy.fuse), got {hook}")
            frames = hook.fuse(frames, enc.trend)  # h_i, (B, N, d)
        parts = [frames.flatten(1)]
        if enc.task is not None:
            parts.append(enc.task)  # (B, te): the same embedding dp3 gets
        return UNetCondition(torch.cat(parts, dim=-1), frames)

    def training_loss(
        self, cond: UNetCondition, action: torch.Tensor, draws: StepDraws | None = None
    ) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        noise = normal_like(action, draws, DIFFUSION_NOISE)  # (B, H, A); before the timesteps
        steps = self.noise_scheduler.config.num_train_timesteps
        t = integers(steps, len(action), action.device, draws, DIFFUSION_TIMESTEPS)  # (B,)
        noisy = self.noise_scheduler.add_noise(action, noise, t)
        pred = self(noisy, t, cond.global_cond, cond.tokens)
        target = action if self.policy_cfg.diffusion.prediction_type == "sample" else noise
        loss_diff = F.mse_loss(pred.float(), target)
        return loss_diff, {"loss_diff": loss_diff}

    def generate(
        self, cond: UNetCondition, generator: torch.Generator | None, noise: torch.Tensor | None
    ) -> torch.Tensor:
        """DDIM from ``noise`` (else drawn from ``generator``); deterministic from there on."""
        global_cond, tokens = cond
        h, a = self.horizon, self.policy_cfg.action_dim
        scheduler = make_scheduler(self.policy_cfg)  # set_timesteps mutates it: one per call
        scheduler.set_timesteps(self.policy_cfg.diffusion.inference_steps)
        if noise is None:  # the initial sample; DDIM (eta=0) is deterministic from here on
            noise = torch.randn(
                (len(global_cond), h.horizon, a),
                generator=generator,
                device=global_cond.device,
                dtype=global_cond.dtype,
            )
        x = noise.to(device=global_cond.device, dtype=global_cond.dtype)  # (B, H, A)
        # What the UNet derives from (timestep, condition) alone, for all steps in one batch.
        b, steps = len(global_cond), scheduler.timesteps
        all_t = steps.to(global_cond.device, torch.long).repeat_interleave(b)
        table = self.block_conditions(all_t, global_cond.repeat(len(steps), 1))
        for i, t in enumerate(steps):
            per_step = self.slice_conditions(table, slice(i * b, (i + 1) * b))
            pred = self(x, None, None, tokens, conditions=per_step)
            x = scheduler.step(pred, t, x).prev_sample
        return x


# --- ACT ----------------------------------------------------------------------------------------
@register("act")
class ACTPolicyBackbone(ACTBackbone, PolicyBackbone):
    """ACT's CVAE transformer (core_policy.act): L1 + kl_weight * KL, z = 0 at inference, u_t as
    one extra condition token, optional temporal ensembling of the executed action."""

    def __init__(self, cfg: PolicyConfig, frame_dim: int, task_dim: int) -> None:
        t = cfg.trend
        super().__init__(cfg, frame_dim, task_dim, t.psi_dim if t.enabled else 0)
        self.horizon = cfg.horizon
        self.ensembler: TemporalEnsembler | None = (
            TemporalEnsembler(cfg.act.ensemble_k) if cfg.act.temporal_ensemble else None
        )

    @classmethod
    def param_counts(cls, module: nn.Module | None) -> tuple[dict[str, int], dict[str, int]]:
        if not isinstance(module, ACTBackbone):
            return {"act_backbone": 0}, {}
        detail = {"act.cvae": n_params(module.cvae), "act.trend_token": n_params(module.trend_proj)}
        return {"act_backbone": n_params(module)}, detail

    @property
    def wants_episode(self) -> bool:
        return self.ensembler is not None

    def condition(self, enc: Encoded, hook: nn.Module | None) -> Encoded:
        return enc  # the tokens are built in ACTBackbone.tokens: [style; task; u_t; frames]

    def training_loss(
        self, cond: Encoded, action: torch.Tensor, draws: StepDraws | None = None
    ) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        current = cond.state[:, -1]  # (B, D_s): the frame the chunk starts acting from
        l1, kl = self.loss(cond.frames, current, action, cond.task, cond.trend, draws)
        return l1 + self.cfg.kl_weight * kl, {"loss_action": l1, "loss_kl": kl}

    def generate(
        self, cond: Encoded, generator: torch.Generator | None, noise: torch.Tensor | None
    ) -> torch.Tensor:
        """Deterministic (style z = 0): ``generator`` and ``noise`` are not used."""
        return self.predict(cond.frames, cond.task, cond.trend)  # (B, H, A)

    def executable(self, actions: torch.Tensor, episode: torch.Tensor | None) -> torch.Tensor:
        if self.ensembler is None:
            return super().executable(actions, episode)
        if episode is None:
            raise ValueError("temporal ensembling needs episode=(B, 2) [seed, step] keys")
        start = self.horizon.n_obs - 1
        return self.ensembler(actions[:, start:], episode.cpu()).to(actions.device)
