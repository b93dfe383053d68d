"""DP3 with Movement Trend Guidance: one policy, every ablation a configuration of it."""

from __future__ import annotations

from typing import Any

import torch
import torch.nn.functional as F
from diffusers import DDIMScheduler
from torch import nn

from core_policy.config import PolicyConfig
from core_policy.encoders import FrameEncoder
from core_policy.normalizer import LimitsNormalizer
from core_policy.trend import TrendPathway
from core_policy.unet import ConditionalUnet1D


def _make_scheduler(cfg: PolicyConfig) -> DDIMScheduler:
    d = cfg.diffusion
    return DDIMScheduler(
        num_train_timesteps=d.train_steps,
        beta_schedule=d.beta_schedule,
        clip_sample=d.clip_sample,
        prediction_type=d.prediction_type,
        set_alpha_to_one=True,
        steps_offset=0,
    )


class MTGPolicy(nn.Module):
    """Point-cloud diffusion policy; ``cfg.trend.enabled=False`` is the DP3 baseline.

    Condition per frame: DP3 uses [f_P; f_q]; MTG uses h_i = F_fuse([f_P; f_q; u_t]) with the
    same width, so the UNet's own FiLM layers are identical in both and the parameter
    overhead is exactly the trend pathway plus the injection branch.
    """

    def __init__(self, cfg: PolicyConfig) -> None:
        super().__init__()
        self.cfg = cfg
        n = cfg.horizon.n_obs
        self.normalizer = LimitsNormalizer(
            {"action": cfg.action_dim, "state": cfg.state_dim, "point_cloud": 3}
        )
        self.obs_encoder = FrameEncoder(cfg.encoder, cfg.state_dim)
        frame_dim = self.obs_encoder.out_dim
        t = cfg.trend
        self.trend = TrendPathway(cfg) if t.enabled else None
        self.fuse = nn.Linear(frame_dim + t.psi_dim, frame_dim) if t.enabled else None
        te = cfg.task_embedding
        self.task_embed = (
            nn.Sequential(nn.Embedding(te.n_tasks, te.dim), nn.Linear(te.dim, te.dim))
            if te.n_tasks
            else None
        )
        global_dim = n * frame_dim + (te.dim if te.n_tasks else 0)
        self.unet = ConditionalUnet1D(
            cfg.action_dim,
            global_dim,
            cfg.unet,
            injection=t.injection if t.enabled else "none",
            gate_bias=t.gate_bias,
            token_dim=frame_dim,
            attn_heads=t.attn_heads,
        )
        self.noise_scheduler = _make_scheduler(cfg)

    def set_normalizer(self, normalizer: LimitsNormalizer) -> None:
        self.normalizer.load_state_dict(normalizer.state_dict())

    # --- conditioning -------------------------------------------------------------------------
    def _condition(
        self, obs: dict[str, torch.Tensor]
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor | None]:
        """-> global_cond (B, G), frame tokens (B, N, d), z_t (B, latent) or None."""
        raw_pc, raw_state = obs["point_cloud"], obs["state"]  # (B, N, P, 3), (B, N, D_s)
        pc = self.normalizer.normalize("point_cloud", raw_pc)
        state = self.normalizer.normalize("state", raw_state)
        f_p, f_q = self.obs_encoder(pc, state)
        frames = torch.cat([f_p, f_q], dim=-1)  # (B, N, d)
        task = self.task_embed(obs["task_id"].long()) if self.task_embed is not None else None
        z = None
        if self.trend is not None and self.fuse is not None:
            norm_in = self.trend.cfg.input_norm
            z = self.trend.latent(
                pc if norm_in else raw_pc, state if norm_in else raw_state, task
            )  # fmt: skip
            u = self.trend.guidance(z)  # (B, psi_dim), shared by every frame
            u = u.unsqueeze(1).expand(-1, frames.shape[1], -1)
            frames = self.fuse(torch.cat([frames, u], dim=-1))  # h_i, (B, N, d)
        parts = [frames.flatten(1)]
        if task is not None:
            parts.append(task)  # (B, te): the same embedding dp3 gets
        return torch.cat(parts, dim=-1), frames, z

    # --- training -----------------------------------------------------------------------------
    def compute_loss(self, batch: dict[str, Any]) -> tuple[torch.Tensor, dict[str, float]]:
        cond, tokens, z = self._condition(batch["obs"])
        action = self.normalizer.normalize("action", batch["action"])  # (B, H, A)
        noise = torch.randn_like(action)
        steps = self.noise_scheduler.config.num_train_timesteps
        t = torch.randint(0, steps, (len(action),), device=action.device)
        noisy = self.noise_scheduler.add_noise(action, noise, t)
        pred = self.unet(noisy, t, cond, tokens)
        target = action if self.cfg.diffusion.prediction_type == "sample" else noise
        loss_diff = F.mse_loss(pred.float(), target)
        loss = loss_diff
        loss_future = torch.zeros((), device=action.device)
        if self.trend is not None and z is not None:
            loss_future = self.trend.future_loss(z.float(), batch["future"])
            if self.cfg.trend.lambda_future > 0:
                loss = loss + self.cfg.trend.lambda_future * loss_future
        metrics = {
            "loss": float(loss.detach()),
            "loss_diff": float(loss_diff.detach()),
            "loss_future": float(loss_future.detach()),
        }
        return loss, metrics

    # --- inference ----------------------------------------------------------------------------
    @torch.no_grad()
    def predict_action(
        self,
        obs: dict[str, torch.Tensor],
        generator: torch.Generator | None = None,
        noise: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """obs -> the n_action executable actions from index N-1, (B, n_a, A), env units.

        The latent is recomputed from this observation window on every call; decoded future
        targets are never computed here (except by the explicit_points ablation).
        """
        with torch.inference_mode():
            return self._sample(obs, generator, noise)

    def _sample(
        self,
        obs: dict[str, torch.Tensor],
        generator: torch.Generator | None,
        noise: torch.Tensor | None,
    ) -> torch.Tensor:
        cond, tokens, _ = self._condition(obs)  # once per call, shared by every denoising step
        h, a = self.cfg.horizon, self.cfg.action_dim
        scheduler = _make_scheduler(self.cfg)
        scheduler.set_timesteps(self.cfg.diffusion.inference_steps)
        if noise is None:  # the initial sample; DDIM (eta=0) is deterministic from here on
            noise = torch.randn(
                (len(cond), h.horizon, a), generator=generator, device=cond.device, dtype=cond.dtype
            )
        x = noise.to(device=cond.device, dtype=cond.dtype)
        # What the UNet derives from (timestep, condition) alone, for all steps in one batch.
        b, steps = len(cond), scheduler.timesteps
        all_t = steps.to(cond.device, torch.long).repeat_interleave(b)
        table = self.unet.conditions(all_t, cond.repeat(len(steps), 1))
        for i, t in enumerate(steps):
            per_step = self.unet.slice_conditions(table, slice(i * b, (i + 1) * b))
            pred = self.unet(x, None, None, tokens, conditions=per_step)
            x = scheduler.step(pred, t, x).prev_sample
        actions = self.normalizer.unnormalize("action", x.float())
        start = h.n_obs - 1
        return actions[:, start : start + h.n_action]
