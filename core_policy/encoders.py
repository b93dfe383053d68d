"""DP3 observation encoders: a PointNet over xyz and a state MLP, applied per frame (or, for
the 2-D baseline, Diffusion Policy's image encoder in the PointNet's place)."""

from __future__ import annotations

import torch
from torch import nn

from core_policy import critical_points
from core_policy.config import EncoderConfig, Observation
from core_policy.critical_points import frame_max, mlp_max_pool, supports
from core_policy.image_encoder import ImageEncoder
from core_policy.kernels import FastKernelModule


class PointNetEncoder(FastKernelModule):
    """DP3's encoder: per-point Linear+LayerNorm+ReLU stack, max-pool, Linear+LayerNorm."""

    def __init__(self, hidden: tuple[int, ...], out_dim: int, in_dim: int = 3) -> None:
        super().__init__()
        layers: list[nn.Module] = []
        for width in hidden:
            layers += [nn.Linear(in_dim, width), nn.LayerNorm(width), nn.ReLU()]
            in_dim = width
        self.mlp = nn.Sequential(*layers)
        self.project = nn.Sequential(nn.Linear(in_dim, out_dim), nn.LayerNorm(out_dim))
        # False gives autograd's plain path (tests and bench/encoder_backward.py compare both).
        self.critical_backward = supports(self.mlp[:-1])
        self.init_fast_kernels()  # fast_kernels: False is the plain path (core_policy.kernels)

    def forward(self, points: torch.Tensor) -> torch.Tensor:
        # points: (B, P, 3) -> (B, out_dim). The same function as project(amax(mlp(points))),
        # computed faster: the per-point layers run on a 2-D (B*P, C) matrix (3-D Linear and
        # LayerNorm backward copy their (B, P, C) gradients), the last ReLU runs after the
        # max-pool (ReLU is monotone, so relu(max(x)) == max(relu(x)) exactly, on P x fewer
        # values), the max-pool is torch's channels-last kernel (frame_max), and CPU training
        # takes the backward through the critical points only (core_policy.critical_points).
        b, p, c = points.shape
        flat = points.reshape(b * p, c)
        if self._critical_backward(flat):
            pooled = mlp_max_pool(flat, self.mlp[:-1], p)  # (B, hidden[-1])
        else:
            per_point = self.mlp[:-1](flat)  # (B*P, hidden[-1]), before the last ReLU
            pooled = frame_max(per_point, p)[0]
        return self.project(self.mlp[-1](pooled))

    def _critical_backward(self, flat: torch.Tensor) -> bool:
        """Training on the CPU in fp32 with the fast kernels on: elsewhere (inference, autocast,
        CUDA, where finding the critical rows would stall the device, a torch without the
        private ops) autograd's own path is used."""
        return (
            self.critical_backward
            and torch.is_grad_enabled()
            and self.use_fast(flat)
            and flat.dtype == torch.float32
            and not torch.is_autocast_enabled("cpu")
            and any(q.requires_grad for q in self.mlp.parameters())
            and critical_points.available()  # last: the one-time probe runs only when needed
        )


class StateEncoder(nn.Module):
    """DP3's state MLP: state_dim -> hidden -> ReLU -> out."""

    def __init__(self, state_dim: int, hidden: int, out_dim: int) -> None:
        super().__init__()
        self.mlp = nn.Sequential(
            nn.Linear(state_dim, hidden), nn.ReLU(), nn.Linear(hidden, out_dim)
        )

    def forward(self, state: torch.Tensor) -> torch.Tensor:
        return self.mlp(state)


class FrameEncoder(nn.Module):
    """Encodes every frame of an observation window independently (shared weights).

    ``observation`` (default: the config's) picks what the first feature reads: the point cloud
    (``self.points``, DP3) or the rendered image (``self.image``, DP); the other is None.
    """

    def __init__(
        self, cfg: EncoderConfig, state_dim: int, observation: Observation | None = None
    ) -> None:
        super().__init__()
        self.observation = observation or cfg.observation
        self.points: PointNetEncoder | None = None
        self.image: ImageEncoder | None = None
        if self.observation == "image":
            self.image = ImageEncoder(cfg.image_width, cfg.image_keypoints, cfg.point_out_dim)
        else:
            self.points = PointNetEncoder(cfg.point_hidden, cfg.point_out_dim)
        self.state = StateEncoder(state_dim, cfg.state_hidden, cfg.state_out_dim)
        self.out_dim = cfg.point_out_dim + cfg.state_out_dim

    def forward(
        self, point_cloud: torch.Tensor, state: torch.Tensor, image: torch.Tensor | None = None
    ) -> tuple[torch.Tensor, ...]:
        # point_cloud: (B, N, P, 3), state: (B, N, D_s), image: (B, N, H, W, 3) uint8 or None
        # -> f_P (B, N, dP) (the image feature for observation "image"), f_q (B, N, dq)
        b, n = state.shape[:2]
        if self.image is not None:
            if image is None:
                raise ValueError(
                    "encoder.observation is 'image' but the observation has no rendered frames: "
                    "the benchmark must render them (MetaWorld: benchmark option image_size)"
                )
            f_p = self.image(image.flatten(0, 1)).view(b, n, -1)
        else:
            assert self.points is not None
            f_p = self.points(point_cloud.flatten(0, 1)).view(b, n, -1)
        f_q = self.state(state.flatten(0, 1)).view(b, n, -1)
        return f_p, f_q
