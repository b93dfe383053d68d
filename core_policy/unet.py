"""ConditionalUnet1D (Diffusion Policy / DP3) with the movement-trend injection variants.

The backbone is DP3's: FiLM from [timestep embedding; global condition] after the first conv
block of every residual block. MTG adds one *extra* modulation on top, selected by ``injection``:

- ``bottleneck``: gated FiLM after each mid block only (the paper's design);
- ``all_blocks``: the same gated FiLM after every residual block;
- ``cross_attention``: cross-attention from bottleneck features to condition tokens;
- ``none``: no extra branch (DP3, and the ``no_gate`` ablation).

Every module that reads the condition (residual blocks and injection branches) is given, at
construction, its own key (its module path, e.g. ``mid.1``); ``block_conditions`` returns the
FiLM / gate tensors in a dict under those keys and each block reads its own. A positional list
would pair tensors with blocks by position alone, so adding or moving a block would hand every
later block its neighbour's projections without any error.
"""

from __future__ import annotations

import itertools
import math
from typing import Any

import torch
import torch.nn.functional as F
from torch import nn

from core_policy.config import Injection, UNetConfig
from core_policy.conv1d import Downsample1d, SameConv1d, Upsample1d


class SinusoidalPosEmb(nn.Module):
    def __init__(self, dim: int) -> None:
        super().__init__()
        self.dim = dim

    def forward(self, t: torch.Tensor) -> torch.Tensor:
        # t: (B,) -> (B, dim)
        half = self.dim // 2
        freq = torch.exp(torch.arange(half, device=t.device) * (-math.log(10000.0) / (half - 1)))
        arg = t.float()[:, None] * freq[None, :]
        return torch.cat([arg.sin(), arg.cos()], dim=-1)


class Conv1dBlock(nn.Sequential):
    """Conv1d -> GroupNorm -> Mish, length preserving."""

    def __init__(self, c_in: int, c_out: int, kernel: int, groups: int) -> None:
        super().__init__(
            SameConv1d(c_in, c_out, kernel),
            nn.GroupNorm(groups, c_out),
            nn.Mish(),
        )


class ResidualBlock(nn.Module):
    """Two conv blocks; the condition modulates the output of the first (DP3).

    ``mode``: ``film`` (per-channel scale and bias, DP3's default), ``add`` (a per-channel bias,
    DP3's ``condition_type: add``) or ``none`` (the block ignores the condition: SimpleDP3's
    ``use_*_condition: false``; no projection is built, since DP3 would never train it).
    """

    cond_key = ""  # set by ConditionalUnet1D: where its FiLM tensors are in block_conditions()

    def __init__(
        self, c_in: int, c_out: int, cond_dim: int, kernel: int, groups: int, mode: str = "film"
    ) -> None:
        super().__init__()
        self.block1 = Conv1dBlock(c_in, c_out, kernel, groups)
        self.block2 = Conv1dBlock(c_out, c_out, kernel, groups)
        self.mode = mode
        width = {"film": 2 * c_out, "add": c_out}.get(mode)
        self.film = (
            nn.Sequential(nn.Mish(), nn.Linear(cond_dim, width)) if width is not None else None
        )
        self.skip = SameConv1d(c_in, c_out, 1) if c_in != c_out else nn.Identity()

    def condition(self, cond: torch.Tensor, act: torch.Tensor | None = None) -> torch.Tensor | None:
        """The FiLM (scale, bias) for ``cond`` (B, cond_dim) -> (B, 2 C_out, 1) (``add``: the
        bias (B, C_out, 1); ``none``: None); ``act`` is mish(cond) when the caller already has it
        (every block applies Mish to the same cond)."""
        if self.film is None:
            return None
        mish, linear = self.film
        return linear(mish(cond) if act is None else act).unsqueeze(-1)

    def forward(self, x: torch.Tensor, cond: torch.Tensor) -> torch.Tensor:
        # x: (B, C_in, T), cond: (B, cond_dim) -> (B, C_out, T)
        return self.run(x, self.condition(cond))

    def run(self, x: torch.Tensor, film: torch.Tensor | None) -> torch.Tensor:
        """forward() given ``film = self.condition(cond)``."""
        out = self.block1(x)
        if self.mode == "film":
            scale, bias = film.chunk(2, dim=1)
            out = out * scale + bias
        elif self.mode == "add":
            out = out + film
        return self.block2(out) + self.skip(x)


class GatedFiLM(nn.Module):
    """y = x + gamma * (x~ - x), x~ = (1 + alpha) x + beta, gamma = sigmoid(W_g c + b_g).

    alpha and beta projections start at zero, so y == x exactly at init whatever the gate;
    the negative gate bias keeps the modulation small while they begin to learn.
    """

    cond_key = ""  # set by ConditionalUnet1D: where its (alpha, beta, gamma) are

    def __init__(self, cond_dim: int, channels: int, gate_bias: float) -> None:
        super().__init__()
        self.alpha = nn.Linear(cond_dim, channels)
        self.beta = nn.Linear(cond_dim, channels)
        self.gate = nn.Linear(cond_dim, channels)
        self.gate_bias = gate_bias
        self.reset_parameters()

    def reset_parameters(self) -> None:
        """Over the Linear layers' own init: alpha, beta zero (the identity), the gate's bias."""
        for lin in (self.alpha, self.beta):
            nn.init.zeros_(lin.weight)
            nn.init.zeros_(lin.bias)
        nn.init.constant_(self.gate.bias, self.gate_bias)

    def condition(
        self, cond: torch.Tensor, act: torch.Tensor | None = None
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """(alpha, beta, gamma) for ``cond`` (B, cond_dim), each (B, C, 1)."""
        alpha = self.alpha(cond).unsqueeze(-1)
        beta = self.beta(cond).unsqueeze(-1)
        gamma = torch.sigmoid(self.gate(cond)).unsqueeze(-1)
        return alpha, beta, gamma

    def forward(self, x: torch.Tensor, cond: torch.Tensor, tokens: torch.Tensor) -> torch.Tensor:
        # x: (B, C, T), cond: (B, cond_dim)
        return self.run(x, self.condition(cond), tokens)

    def run(
        self, x: torch.Tensor, proj: tuple[torch.Tensor, ...], tokens: torch.Tensor
    ) -> torch.Tensor:
        """forward() given ``proj = self.condition(cond)``."""
        alpha, beta, gamma = proj
        modulated = (1 + alpha) * x + beta
        return x + gamma * (modulated - x)


class CrossAttention(nn.Module):
    """Bottleneck features (queries, one per time step) attend to condition tokens.

    The output projection starts at zero so this branch, too, is the identity at init.
    """

    cond_key = ""  # set by ConditionalUnet1D (its condition is None: it reads the tokens)

    def __init__(self, channels: int, token_dim: int, heads: int) -> None:
        super().__init__()
        self.norm = nn.GroupNorm(1, channels)
        self.attn = nn.MultiheadAttention(
            channels, heads, kdim=token_dim, vdim=token_dim, batch_first=True
        )
        self.reset_parameters()

    def reset_parameters(self) -> None:
        """Over the attention's own init: the output projection zero (the identity)."""
        nn.init.zeros_(self.attn.out_proj.weight)
        nn.init.zeros_(self.attn.out_proj.bias)

    def condition(self, cond: torch.Tensor, act: torch.Tensor | None = None) -> None:
        return None

    def forward(self, x: torch.Tensor, cond: torch.Tensor, tokens: torch.Tensor) -> torch.Tensor:
        return self.run(x, None, tokens)

    def run(self, x: torch.Tensor, proj: None, tokens: torch.Tensor) -> torch.Tensor:
        # x: (B, C, T), tokens: (B, S, token_dim)
        q = self.norm(x).transpose(1, 2)  # (B, T, C)
        out, _ = self.attn(q, tokens, tokens, need_weights=False)
        return x + out.transpose(1, 2)


class NoInjection(nn.Module):
    """The identity where a level has no injection branch (keeps the [res, inj] pairing)."""

    cond_key = ""  # set by ConditionalUnet1D (its condition is None)

    def condition(self, cond: torch.Tensor, act: torch.Tensor | None = None) -> None:
        return None

    def forward(self, x: torch.Tensor, cond: torch.Tensor, tokens: torch.Tensor) -> torch.Tensor:
        return x

    def run(self, x: torch.Tensor, proj: None, tokens: torch.Tensor) -> torch.Tensor:
        return x


class ConditionalUnet1D(nn.Module):
    def __init__(
        self,
        action_dim: int,
        global_cond_dim: int,
        cfg: UNetConfig,
        injection: Injection = "none",
        gate_bias: float = -2.0,
        token_dim: int = 0,
        attn_heads: int = 8,
    ) -> None:
        super().__init__()
        d = cfg.step_embed_dim
        self.step_embed = nn.Sequential(
            SinusoidalPosEmb(d), nn.Linear(d, 4 * d), nn.Mish(), nn.Linear(4 * d, d)
        )
        cond_dim = d + global_cond_dim
        k, g = cfg.kernel_size, cfg.n_groups
        dims = (action_dim, *cfg.down_dims)
        pairs = list(itertools.pairwise(dims))

        def inject(channels: int, where: str) -> nn.Module:
            if injection == "all_blocks" or (injection == "bottleneck" and where == "mid"):
                return GatedFiLM(cond_dim, channels, gate_bias)
            if injection == "cross_attention" and where == "mid":
                return CrossAttention(channels, token_dim, attn_heads)
            return NoInjection()

        use = {"down": cfg.use_down_condition, "mid": cfg.use_mid_condition}
        use["up"] = cfg.use_up_condition

        def level(c_in: int, c_out: int, where: str, blocks: int) -> nn.ModuleList:
            """``blocks`` (residual block, injection) pairs, flattened: [res, inj, res, inj...]."""
            mode = cfg.condition_type if use[where] else "none"
            modules: list[nn.Module] = []
            for i in range(blocks):
                modules.append(
                    ResidualBlock(c_in if i == 0 else c_out, c_out, cond_dim, k, g, mode)
                )
                modules.append(inject(c_out, where))
            return nn.ModuleList(modules)

        self.down = nn.ModuleList()
        self.downsample = nn.ModuleList()
        for i, (c_in, c_out) in enumerate(pairs):
            self.down.append(level(c_in, c_out, "down", cfg.blocks_per_level))
            last = i == len(pairs) - 1
            self.downsample.append(nn.Identity() if last else Downsample1d(c_out))
        mid = cfg.down_dims[-1]
        self.mid = level(mid, mid, "mid", cfg.mid_blocks)
        self.up = nn.ModuleList()
        self.upsample = nn.ModuleList()
        for c_in, c_out in reversed(pairs[1:]):  # every up level upsamples (as in DP/DP3)
            self.up.append(level(2 * c_out, c_in, "up", cfg.blocks_per_level))
            self.upsample.append(Upsample1d(c_in))
        start = cfg.down_dims[0]
        self.final = nn.Sequential(
            Conv1dBlock(start, start, k, g), SameConv1d(start, action_dim, 1)
        )

        # every module that reads the condition, in the order forward() uses them, each keyed
        # by its module path (unique, and the prefix of its weights in the state_dict)
        self._conditioned: list[nn.Module] = []
        for prefix, levels in (("down", self.down), ("mid", [self.mid]), ("up", self.up)):
            for i, lvl in enumerate(levels):
                for j, module in enumerate(lvl):
                    module.cond_key = f"{prefix}.{i}.{j}" if prefix != "mid" else f"mid.{j}"
                    self._conditioned.append(module)

    def block_conditions(self, timestep: torch.Tensor, global_cond: torch.Tensor) -> dict[str, Any]:
        """Everything the network derives from (timestep, global_cond) alone: each block's
        FiLM / gate projections of [step embedding; global condition], under the block's
        ``cond_key`` (None for a block that reads none). Rows are independent, so a sampler can
        compute them for all its denoising steps in one call and slice (``slice_conditions``);
        ``forward`` computes them itself when not given.
        """
        cond = torch.cat([self.step_embed(timestep), global_cond], dim=-1)  # (B, cond_dim)
        act = F.mish(cond)  # each FiLM's Mish(cond), the same for every block: computed once
        return {m.cond_key: m.condition(cond, act) for m in self._conditioned}

    @staticmethod
    def slice_conditions(conditions: dict[str, Any], rows: slice) -> dict[str, Any]:
        """The rows ``rows`` of every block's condition tensors (B first in each)."""

        def rows_of(c: Any) -> Any:  # None, a tensor, or a tuple of tensors (gated FiLM)
            if c is None:
                return None
            return tuple(t[rows] for t in c) if isinstance(c, tuple) else c[rows]

        return {key: rows_of(c) for key, c in conditions.items()}

    def forward(
        self,
        sample: torch.Tensor,
        timestep: torch.Tensor | None,
        global_cond: torch.Tensor | None,
        tokens: torch.Tensor | None = None,
        conditions: dict[str, Any] | None = None,
    ) -> torch.Tensor:
        # sample: (B, H, A), timestep: (B,), global_cond: (B, G), tokens: (B, S, token_dim);
        # conditions: self.block_conditions(timestep, global_cond), then timestep/global_cond
        # are unused; each block reads its own entry (a missing one is a KeyError, not a shift)
        if conditions is None:
            conditions = self.block_conditions(timestep, global_cond)
        tok = tokens if tokens is not None else sample.new_zeros(sample.shape[0], 0, 0)

        def run(blocks: nn.ModuleList, x: torch.Tensor) -> torch.Tensor:
            for i in range(0, len(blocks), 2):  # (residual block, injection) pairs
                res, inj = blocks[i], blocks[i + 1]
                x = res.run(x, conditions[res.cond_key])
                x = inj.run(x, conditions[inj.cond_key], tok)
            return x

        x = sample.transpose(1, 2)  # (B, A, H)
        skips = []
        for blocks, down in zip(self.down, self.downsample, strict=True):
            x = run(blocks, x)
            skips.append(x)
            x = down(x)
        x = run(self.mid, x)
        for blocks, up in zip(self.up, self.upsample, strict=True):
            x = run(blocks, torch.cat([x, skips.pop()], dim=1))
            x = up(x)
        return self.final(x).transpose(1, 2)  # (B, H, A)
