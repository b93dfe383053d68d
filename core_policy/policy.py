"""DP3 with Movement Trend Guidance: one policy, every ablation a configuration of it."""

from __future__ import annotations

from typing import Any

import torch
from torch import nn

from core_policy.backbones import BACKBONES, Encoded, PolicyBackbone, backbone_class
from core_policy.config import PolicyConfig
from core_policy.encoders import FrameEncoder
from core_policy.kernels import set_fast_kernels
from core_policy.normalizer import LimitsNormalizer
from core_policy.streams import StepDraws
from core_policy.trend import TrendPathway


class MTGPolicy(nn.Module):
    """Point-cloud policy; ``cfg.trend.enabled=False`` is the DP3 baseline.

    The policy owns what every action generator shares: the normalizer, DP3's observation
    encoder, the task embedding and the trend pathway (z_t, u_t and the future-target loss). The
    generator itself is a plug-in (core_policy.backbones): ``cfg.backbone`` names a registered
    backbone, built as ``self.<name>`` (``self.unet``: DP3's diffusion UNet, the default;
    ``self.act``: ACT's CVAE transformer), every other registered name None. How u_t enters is
    the backbone's too: the UNet's early fusion h_i = F_fuse([f_P; f_q; u_t]) keeps the frame
    width, so its own FiLM layers are identical with and without the trend and the overhead is
    exactly the trend pathway plus the injection branch; ACT takes u_t as one extra condition
    token instead (ACT + Trend's overhead over ACT: the trend pathway plus that token's
    projection). A backbone's trend-hook module is registered as ``self.fuse`` (None for ACT).

    The construction order below (normalizer, encoder, trend, fuse, task embedding, backbone) is
    what fixes the RNG draws at init, the ``parameters()`` order and the state_dict keys of every
    run trained so far; it must not change (bench/refactor_identity.py, tests/core_policy/pins.py).
    """

    def __init__(self, cfg: PolicyConfig) -> None:
        super().__init__()
        self.cfg = cfg
        kind = backbone_class(cfg.backbone)
        self.normalizer = LimitsNormalizer(
            {"action": cfg.action_dim, "state": cfg.state_dim, "point_cloud": 3}
        )
        self.obs_encoder = FrameEncoder(cfg.encoder, cfg.state_dim)
        frame_dim = self.obs_encoder.out_dim
        self.trend = TrendPathway(cfg) if cfg.trend.enabled else None
        # Named ``fuse`` after the UNet's F_fuse, the hook every checkpoint so far holds.
        self.fuse = kind.trend_hook(cfg, frame_dim)
        te = cfg.task_embedding
        self.task_embed = (
            nn.Sequential(nn.Embedding(te.n_tasks, te.dim), nn.Linear(te.dim, te.dim))
            if te.n_tasks
            else None
        )
        for name in BACKBONES:  # every backbone attribute exists; only the chosen one is built
            setattr(self, name, None)
        setattr(self, cfg.backbone, kind(cfg, frame_dim, te.dim if te.n_tasks else 0))
        set_fast_kernels(self, cfg.fast_kernels)  # CPU only in any case (core_policy.kernels)

    @property
    def backbone(self) -> PolicyBackbone:
        """The action generator ``cfg.backbone`` names (``self.unet`` or ``self.act``)."""
        return getattr(self, self.cfg.backbone)

    @property
    def wants_episode(self) -> bool:
        """True when predict_action needs the evaluator's (episode seed, step) keys."""
        return self.backbone.wants_episode

    def set_normalizer(self, normalizer: LimitsNormalizer) -> None:
        """Load fitted limits (train() fits its own): the API ../shared/peer/side_by_side.py
        calls to give both codes the same normalization."""
        self.normalizer.load_state_dict(normalizer.state_dict())

    # --- encoding -----------------------------------------------------------------------------
    def encode(self, obs: dict[str, torch.Tensor]) -> Encoded:
        """What every backbone reads: frames [f_P; f_q] (B, N, d), the normalized states
        (B, N, D_s), the task embedding (B, te) or None, z_t (B, latent) and u_t (B, psi_dim) or
        None (no trend pathway)."""
        raw_pc, raw_state = obs["point_cloud"], obs["state"]  # (B, N, P, 3), (B, N, D_s)
        pc = self.normalizer.normalize("point_cloud", raw_pc)
        state = self.normalizer.normalize("state", raw_state)
        f_p, f_q = self.obs_encoder(pc, state, obs.get("image"))  # image: (B, N, H, W, 3)
        task = self.task_embed(obs["task_id"].long()) if self.task_embed is not None else None
        z = u = None
        if self.trend is not None:
            norm_in = self.trend.cfg.input_norm
            z = self.trend.latent(pc if norm_in else raw_pc, state if norm_in else raw_state, task)
            u = self.trend.guidance(z)  # (B, psi_dim), shared by every frame
        return Encoded(torch.cat([f_p, f_q], dim=-1), state, task, z, u)

    # --- training -----------------------------------------------------------------------------
    def compute_loss(
        self, batch: dict[str, Any], draws: StepDraws | None = None
    ) -> tuple[torch.Tensor, dict[str, float]]:
        """The backbone's loss + lambda_future * L_future; metrics: ``loss``, the backbone's
        terms (UNet: loss_diff; ACT: loss_action, loss_kl), ``loss_future``. ``draws``: the
        step's random numbers by purpose (core_policy.streams; train() passes them, so that
        variants of one seed share them); None draws from torch's global stream."""
        if draws is not None:
            draws.seed_dropout()
        enc = self.encode(batch["obs"])
        backbone = self.backbone
        cond = backbone.condition(enc, self.fuse)
        action = self.normalizer.normalize("action", batch["action"])  # (B, H, A)
        loss, terms = backbone.training_loss(cond, action, draws)
        loss, loss_future = self._with_future_loss(loss, enc.z, batch["future"], draws)
        metrics = {"loss": float(loss.detach())}
        metrics |= {name: float(term.detach()) for name, term in terms.items()}
        metrics["loss_future"] = float(loss_future.detach())
        return loss, metrics

    def _with_future_loss(
        self,
        loss: torch.Tensor,
        z: torch.Tensor | None,
        future: torch.Tensor,
        draws: StepDraws | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """(loss + lambda_future * L_future, L_future): the trend pathway's auxiliary term, the
        same for either backbone; L_future is logged even when lambda is 0 (no_future_loss)."""
        if self.trend is None or z is None:
            return loss, torch.zeros((), device=loss.device)
        loss_future = self.trend.future_loss(z.float(), future, draws)
        if self.cfg.trend.lambda_future > 0:
            loss = loss + self.cfg.trend.lambda_future * loss_future
        return loss, loss_future

    # --- inference ----------------------------------------------------------------------------
    @torch.no_grad()
    def predict_action(
        self,
        obs: dict[str, torch.Tensor],
        generator: torch.Generator | None = None,
        noise: torch.Tensor | None = None,
        episode: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """obs -> the n_action executable actions from index N-1, (B, n_a, A), env units.

        The latent is recomputed from this observation window on every call; decoded future
        targets are never computed here (except by the explicit_points ablation). ACT ignores
        ``generator`` and ``noise`` (it is deterministic: z = 0); ``episode`` (B, 2) [seed, step]
        keys its temporal ensembling (``wants_episode``), which needs them.
        """
        with torch.inference_mode():
            backbone = self.backbone
            cond = backbone.condition(self.encode(obs), self.fuse)  # once, for every DDIM step
            chunk = backbone.generate(cond, generator, noise)  # (B, H, A), normalized
            actions = self.normalizer.unnormalize("action", chunk.float())
            return backbone.executable(actions, episode)
