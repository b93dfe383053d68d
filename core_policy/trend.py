"""The movement-trend pathway (paper, Method): E_trend -> F_phi -> z_t, G_omega head, psi.

z_t is trained to recover sparse future gripper targets, but only z_t (through psi) reaches the
action policy; the decoded targets are a training signal and are never used at inference,
except in the ``explicit_points`` ablation, which conditions on them on purpose.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from diffusers import DDPMScheduler
from torch import nn

from core_policy.config import PolicyConfig
from core_policy.encoders import FrameEncoder
from core_policy.streams import TREND_NOISE, TREND_TIMESTEPS, StepDraws, integers, normal_like
from core_policy.unet import SinusoidalPosEmb


class MLPHead(nn.Module):
    """G_omega: z_t -> K x 2 x 4 targets, trained by regression (MSE)."""

    def __init__(self, latent_dim: int, n_targets: int) -> None:
        super().__init__()
        self.linear = nn.Linear(latent_dim, n_targets)

    def predict(self, z: torch.Tensor) -> torch.Tensor:
        return self.linear(z)  # (B, 8K)

    def loss(
        self, z: torch.Tensor, target: torch.Tensor, draws: StepDraws | None = None
    ) -> torch.Tensor:
        return F.mse_loss(self.predict(z), target)


class DiffusionHead(nn.Module):
    """The ``diffusion_predictor`` ablation: a small conditional denoiser over the 8K targets.

    Trained with the denoising (clean-sample) objective given z_t; sampling is only needed for
    ``explicit_points`` and diagnostics, never by the default latent conditioning.
    """

    def __init__(self, latent_dim: int, n_targets: int, hidden: int, steps: int) -> None:
        super().__init__()
        self.time = nn.Sequential(
            SinusoidalPosEmb(_TIME_DIM), nn.Linear(_TIME_DIM, _TIME_DIM), nn.Mish()
        )
        self.net = nn.Sequential(
            nn.Linear(n_targets + _TIME_DIM + latent_dim, hidden),
            nn.Mish(),
            nn.Linear(hidden, n_targets),
        )
        self.scheduler = DDPMScheduler(
            num_train_timesteps=steps,
            beta_schedule="squaredcos_cap_v2",
            prediction_type="sample",
            clip_sample=False,
        )
        self.steps = steps

    def _denoise(self, y: torch.Tensor, t: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
        return self.net(torch.cat([y, self.time(t), z], dim=-1))

    def loss(
        self, z: torch.Tensor, target: torch.Tensor, draws: StepDraws | None = None
    ) -> torch.Tensor:
        noise = normal_like(target, draws, TREND_NOISE)  # the trend pathway's own streams
        t = integers(self.steps, len(target), target.device, draws, TREND_TIMESTEPS)
        noisy = self.scheduler.add_noise(target, noise, t)
        return F.mse_loss(self._denoise(noisy, t, z), target)

    @torch.no_grad()
    def predict(self, z: torch.Tensor) -> torch.Tensor:
        y = torch.randn(len(z), self.net[-1].out_features, device=z.device)
        for t in self.scheduler.timesteps:
            tt = torch.full((len(z),), int(t), device=z.device, dtype=torch.long)
            y = self.scheduler.step(self._denoise(y, tt, z), int(t), y).prev_sample
        return y


class TrendPathway(nn.Module):
    """Observation window -> (z_t, u_t) and the auxiliary future-target loss."""

    def __init__(self, cfg: PolicyConfig) -> None:
        super().__init__()
        t, n = cfg.trend, cfg.horizon.n_obs
        self.cfg = t
        # E_trend, separate weights; over the point cloud whatever the policy's own encoder sees
        self.encoder = FrameEncoder(cfg.encoder, cfg.state_dim, observation="point_cloud")
        in_dim = n * (self.encoder.out_dim + cfg.state_dim)
        te = cfg.task_embedding
        self.task_dim = te.dim if (te.n_tasks and t.task_conditioned) else 0
        in_dim += self.task_dim  # the policy's shared task embedding, mixed training only
        width = (
            t.hidden_dim
            if t.predictor == "mlp"
            else diffusion_predictor_width(in_dim, t.hidden_dim, t.latent_dim, cfg.n_targets)
        )
        self.f_phi = nn.Sequential(  # two hidden layers; z_t is the second
            nn.Linear(in_dim, width),
            nn.ReLU(),
            nn.Linear(width, t.latent_dim),
            nn.ReLU(),
        )
        if t.predictor == "mlp":
            self.head: MLPHead | DiffusionHead = MLPHead(t.latent_dim, cfg.n_targets)
        else:
            self.head = DiffusionHead(
                t.latent_dim, cfg.n_targets, width, t.predictor_diffusion_steps
            )
        psi_in = cfg.n_targets if t.conditioning == "explicit_points" else t.latent_dim
        self.psi = nn.Sequential(
            nn.Linear(psi_in, t.psi_dim), nn.Mish(), nn.Linear(t.psi_dim, t.psi_dim)
        )

    def latent(
        self, point_cloud: torch.Tensor, state: torch.Tensor, task: torch.Tensor | None = None
    ) -> torch.Tensor:
        # point_cloud: (B, N, P, 3), state: (B, N, D_s), task: (B, te) or None -> z_t: (B, latent)
        f_p, f_q = self.encoder(point_cloud, state)
        e = torch.cat([f_p, f_q, state], dim=-1).flatten(1)  # (B, N * (e + D_s))
        if self.task_dim:
            if task is None:
                raise ValueError("a task-conditioned trend pathway needs the task embedding")
            e = torch.cat([e, task], dim=-1)  # (B, N * (e + D_s) + te)
        return self.f_phi(e)

    def guidance(self, z: torch.Tensor) -> torch.Tensor:
        """u_t = psi(z_t) (B, psi_dim); explicit_points embeds the decoded targets instead."""
        if self.cfg.conditioning == "explicit_points":
            return self.psi(self.head.predict(z))
        return self.psi(z)

    def future_loss(
        self, z: torch.Tensor, future: torch.Tensor, draws: StepDraws | None = None
    ) -> torch.Tensor:
        # future: (B, K, 2, 4) in the benchmark's own frame, not normalized (paper)
        return self.head.loss(z, future.flatten(1), draws)


_TIME_DIM = 32  # the denoiser's timestep embedding


def diffusion_predictor_width(in_dim: int, hidden_dim: int, latent_dim: int, n_targets: int) -> int:
    """Hidden width w shared by F_phi and the denoiser so that the diffusion predictor as a
    whole (F_phi + denoiser) has the parameters of the default one (F_phi + MLP head).

    The paper's ablation replaces "the default MLP trend predictor"; matching only the 8K-output
    linear head would leave the denoiser ~20 units wide, too weak to be a fair alternative. Both
    halves get the same width, so neither is starved; z_t keeps latent_dim (psi is unchanged).
    """
    mlp = (in_dim + 1) * hidden_dim + (hidden_dim + 1) * latent_dim + (latent_dim + 1) * n_targets
    time = _TIME_DIM * _TIME_DIM + _TIME_DIM
    fixed = latent_dim + n_targets + time  # F_phi's output bias, denoiser's output bias, time MLP
    per_unit = (in_dim + 1 + latent_dim) + (n_targets + _TIME_DIM + latent_dim + 1 + n_targets)
    return max(16, round((mlp - fixed) / per_unit))
