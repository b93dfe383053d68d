"""ACT (Zhao et al. 2023) as a backbone of the one policy: a CVAE transformer over action chunks.

What is ACT's and what is shared. ACT's own parts are here: a transformer encoder over
condition tokens, a transformer decoder whose H learned queries read out a chunk of H actions
(L1 loss), and a CVAE encoder over [CLS; current state; the action chunk] that infers a style
latent z ~ N(mu, sigma) during training (KL to N(0, I), weighted by ``kl_weight``); at inference
z = 0 and the CVAE encoder is never run. Everything else is the policy's (core_policy.policy):
the normalizer, DP3's observation encoders, the task embedding, the trend pathway, and the data,
sampler, training loop, EMA, checkpoints and evaluation.

Observation tokens: one token per observation frame, the DP3 frame feature [f_P; f_q] (PointNet
over the frame's xyz + state MLP) projected to d_model. Point-group tokens (a token per local
patch, like ACT's per-pixel ResNet features) would give the attention more to look at, but they
need a different point encoder; per-frame DP3 features keep the observation pathway identical to
the UNet policy's, so ACT vs DP3 compares backbones and ACT vs ACT + Trend compares the trend
pathway alone, which is what the paper's architecture-transfer ablation asks.

Condition tokens, in order: [style z; task (mixed training); trend u_t (ACT + Trend); frame
tokens x N], each with a learned position embedding (ACT learns the embeddings of its latent and
proprio tokens too). The trend token is u_t = psi(z_t) from the same pathway the UNet policy
uses ("supplied as an additional condition"); plain ACT has no such token at all.

Layers are torch's own ``nn.TransformerEncoderLayer`` / ``nn.TransformerDecoderLayer``, post-norm
with ReLU as in ACT's DETR-derived code, and a final LayerNorm after the decoder (DETR's).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from core_policy.config import ACTConfig, PolicyConfig
from core_policy.streams import ACT_STYLE, StepDraws, normal_like


def sinusoid_table(n_positions: int, dim: int) -> torch.Tensor:
    """The fixed (n_positions, dim) sinusoidal position table ACT's CVAE encoder uses."""
    pos = torch.arange(n_positions, dtype=torch.float32)[:, None]
    idx = torch.arange(dim, dtype=torch.float32)[None, :]
    angle = pos / torch.pow(10000.0, 2 * torch.div(idx, 2, rounding_mode="floor") / dim)
    return torch.where(idx.long() % 2 == 0, torch.sin(angle), torch.cos(angle))


def _encoder(cfg: ACTConfig, layers: int) -> nn.TransformerEncoder:
    layer = nn.TransformerEncoderLayer(
        cfg.d_model, cfg.n_heads, cfg.ff_dim, cfg.dropout, batch_first=True
    )
    # nested tensors only pay off with padding masks; without them they only warn
    return nn.TransformerEncoder(layer, layers, enable_nested_tensor=False)


class CVAEEncoder(nn.Module):
    """q(z | state, action chunk): [CLS; state; a_1..a_H] -> transformer -> (mu, logvar).

    Only compute_loss runs it: the training targets are its input, so it cannot exist at test
    time, and ACT samples with z = 0 (the prior's mean) instead.
    """

    def __init__(self, cfg: ACTConfig, state_dim: int, action_dim: int, horizon: int) -> None:
        super().__init__()
        d = cfg.d_model
        self.cls = nn.Parameter(torch.zeros(1, 1, d))
        self.state_proj = nn.Linear(state_dim, d)
        self.action_proj = nn.Linear(action_dim, d)
        self.register_buffer("pos", sinusoid_table(horizon + 2, d), persistent=False)
        self.encoder = _encoder(cfg, cfg.cvae_layers)
        self.to_latent = nn.Linear(d, 2 * cfg.latent_dim)

    def reset_parameters(self) -> None:
        """The CLS token's initial value (zeros; the layers reset themselves)."""
        nn.init.zeros_(self.cls)

    def forward(
        self, state: torch.Tensor, action: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        # state: (B, D_s) current frame, action: (B, H, A) normalized -> mu, logvar (B, latent)
        b = len(state)
        tokens = torch.cat(
            [self.cls.expand(b, -1, -1), self.state_proj(state)[:, None], self.action_proj(action)],
            dim=1,
        )  # (B, H + 2, d)
        out = self.encoder(tokens + self.pos.to(tokens.dtype))
        mu, logvar = self.to_latent(out[:, 0]).chunk(2, dim=-1)
        return mu, logvar


def kl_to_standard_normal(mu: torch.Tensor, logvar: torch.Tensor) -> torch.Tensor:
    """KL(N(mu, exp(logvar)) || N(0, I)), summed over latent dims, mean over the batch (ACT)."""
    return (-0.5 * (1 + logvar - mu.pow(2) - logvar.exp())).sum(-1).mean()


class ACTBackbone(nn.Module):
    """Condition tokens + style latent -> a chunk of H normalized actions (B, H, A)."""

    def __init__(
        self, cfg: PolicyConfig, frame_dim: int, task_dim: int = 0, trend_dim: int = 0
    ) -> None:
        super().__init__()
        a, h = cfg.act, cfg.horizon
        d = a.d_model
        self.cfg = a
        self.latent_dim = a.latent_dim
        self.frame_proj = nn.Linear(frame_dim, d)
        self.style_proj = nn.Linear(a.latent_dim, d)
        self.task_proj = nn.Linear(task_dim, d) if task_dim else None
        self.trend_proj = nn.Linear(trend_dim, d) if trend_dim else None
        n_tokens = 1 + h.n_obs + (task_dim > 0) + (trend_dim > 0)
        self.token_pos = nn.Parameter(torch.randn(n_tokens, d) * 0.02)
        self.encoder = _encoder(a, a.enc_layers)
        dec_layer = nn.TransformerDecoderLayer(d, a.n_heads, a.ff_dim, a.dropout, batch_first=True)
        self.decoder = nn.TransformerDecoder(dec_layer, a.dec_layers, norm=nn.LayerNorm(d))
        self.queries = nn.Parameter(torch.randn(h.horizon, d) * 0.02)  # one per chunk step
        self.head = nn.Linear(d, cfg.action_dim)
        self.cvae = CVAEEncoder(a, cfg.state_dim, cfg.action_dim, h.horizon)

    def reset_parameters(self) -> None:
        """The learned positions and queries, N(0, 0.02^2) as at construction (the layers
        reset themselves)."""
        nn.init.normal_(self.token_pos, std=0.02)
        nn.init.normal_(self.queries, std=0.02)

    def tokens(
        self,
        frames: torch.Tensor,
        style: torch.Tensor,
        task: torch.Tensor | None = None,
        trend: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """The encoder's input tokens (B, S, d), S = 1 + [task] + [trend] + N."""
        # frames: (B, N, frame_dim), style: (B, latent), task: (B, te), trend: (B, psi_dim)
        parts = [self.style_proj(style)[:, None]]
        if self.task_proj is not None:
            if task is None:
                raise ValueError("this ACT has a task token: the observation needs task_id")
            parts.append(self.task_proj(task)[:, None])
        if self.trend_proj is not None:
            if trend is None:
                raise ValueError("ACT + Trend needs the trend guidance u_t")
            parts.append(self.trend_proj(trend)[:, None])
        parts.append(self.frame_proj(frames))
        return torch.cat(parts, dim=1) + self.token_pos.to(frames.dtype)

    def forward(
        self,
        frames: torch.Tensor,
        style: torch.Tensor,
        task: torch.Tensor | None = None,
        trend: torch.Tensor | None = None,
    ) -> torch.Tensor:
        memory = self.encoder(self.tokens(frames, style, task, trend))  # (B, S, d)
        queries = self.queries.to(memory.dtype).expand(len(memory), -1, -1)  # (B, H, d)
        return self.head(self.decoder(queries, memory))  # (B, H, A)

    def loss(
        self,
        frames: torch.Tensor,
        state: torch.Tensor,
        action: torch.Tensor,
        task: torch.Tensor | None = None,
        trend: torch.Tensor | None = None,
        draws: StepDraws | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """(L1 over the chunk, KL of the style posterior); ``action`` (B, H, A) normalized,
        ``state`` (B, D_s) the current frame's normalized state."""
        mu, logvar = self.cvae(state, action)
        style = mu + normal_like(mu, draws, ACT_STYLE) * (0.5 * logvar).exp()  # reparameterised
        pred = self(frames, style, task, trend)
        return F.l1_loss(pred.float(), action), kl_to_standard_normal(mu.float(), logvar.float())

    def predict(
        self,
        frames: torch.Tensor,
        task: torch.Tensor | None = None,
        trend: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """The chunk (B, H, A) with the prior's mean style z = 0; the CVAE encoder is not run."""
        style = frames.new_zeros(len(frames), self.latent_dim)
        return self(frames, style, task, trend)


class TemporalEnsembler:
    """ACT's temporal ensembling across replanning calls, per episode.

    The policy is queried every step; every chunk predicted so far that covers the current step
    votes for its action with weight exp(-k * i), i = 0 the oldest (ACT, section IV: a small k
    favours old predictions and smooths the motion). Episodes are told apart by the evaluator's
    (episode seed, step) key; step 0 starts an episode afresh.
    """

    def __init__(self, k: float) -> None:
        self.k = k
        self._chunks: dict[int, list[tuple[int, torch.Tensor]]] = {}

    def reset(self) -> None:
        self._chunks.clear()

    def __call__(self, chunk: torch.Tensor, episode: torch.Tensor) -> torch.Tensor:
        # chunk: (B, L, A) actions for steps t, t+1, ...; episode: (B, 2) [seed, step] -> (B, 1, A)
        out = []
        for row, (seed, step) in enumerate(episode.tolist()):
            kept = [] if step == 0 else self._chunks.get(seed, [])
            kept = [(s, c) for s, c in kept if step - s < len(c)] + [(step, chunk[row])]
            self._chunks[seed] = kept
            votes = torch.stack([c[step - s] for s, c in kept])  # (n, A), oldest first
            w = torch.exp(
                -self.k * torch.arange(len(votes), dtype=votes.dtype, device=votes.device)
            )
            out.append((w[:, None] * votes).sum(0) / w.sum())
        return torch.stack(out)[:, None]
