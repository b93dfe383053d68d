"""Typed configuration of the one shared policy, its training and its evaluation.

Every ablation variant is a value of these models, never a forked module. All models forbid
unknown keys so that a typo in a spec fails loudly instead of silently training the default.
"""

from __future__ import annotations

from typing import Annotated, Any, ClassVar, Literal

from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    SerializationInfo,
    SerializerFunctionWrapHandler,
    field_validator,
    model_serializer,
    model_validator,
)

# Upper bounds. Every count and size has a sanity limit far above any real use, so that a typo
# (``epochs: 99999999999999999999999``) is a validation error at once instead of a plan that
# never finishes or an allocation that takes the machine down:
#   widths (layers, embeddings) <= MAX_WIDTH, point counts <= MAX_POINTS, epochs <= MAX_EPOCHS,
#   batch sizes <= MAX_BATCH, episode steps <= MAX_STEPS, diffusion steps <= MAX_DIFFUSION_STEPS,
#   seeds in [0, MAX_SEED] (numpy and the simulators take 32-bit seeds).
MAX_WIDTH = 16_384
MAX_LAYERS = 16
MAX_POINTS = 100_000
MAX_EPOCHS = 100_000
MAX_BATCH = 65_536
MAX_STEPS = 100_000
MAX_DIFFUSION_STEPS = 10_000
MAX_SEED = 2**31 - 1

Width = Annotated[int, Field(gt=0, le=MAX_WIDTH)]


class StrictModel(BaseModel):
    """Unknown keys are errors and values are immutable: every config and spec model's base."""

    model_config = ConfigDict(extra="forbid", frozen=True)


_Strict = StrictModel


class _Versioned(_Strict):
    """A model that gained fields after run keys were already in use.

    Run keys hash ``model_dump`` of the whole config (ablate/plan/runs.py). Fields named in
    ``_LATE_FIELDS`` are left out of the dump while they hold their default, so every config
    written before they existed (dp3, ours, every shipped variant) serializes byte for byte as
    before and keeps its run key; set to anything else they are dumped like any other field, and
    loading a dump without them gives the default back (the same config).
    """

    _LATE_FIELDS: ClassVar[tuple[str, ...]] = ()

    @model_serializer(mode="wrap")
    def _omit_late_defaults(
        self, handler: SerializerFunctionWrapHandler, info: SerializationInfo
    ) -> dict[str, Any]:
        data = handler(self)
        for name in self._LATE_FIELDS:
            if name in data and self._omitted(name):
                del data[name]
        return data

    def _omitted(self, name: str) -> bool:
        """Whether late field ``name`` stays out of the dump: while it holds its default."""
        return getattr(self, name) == type(self).model_fields[name].default


Observation = Literal["point_cloud", "image"]


class EncoderConfig(_Versioned):
    """DP3 PointNet over xyz plus a state MLP (per observation frame); ``observation: image``
    swaps the PointNet for Diffusion Policy's image encoder (core_policy.image_encoder) over
    the benchmark's rendered frames, with ``point_out_dim`` as its feature size."""

    _LATE_FIELDS: ClassVar[tuple[str, ...]] = ("observation", "image_width", "image_keypoints")

    point_hidden: tuple[Width, ...] = Field((64, 128, 256), max_length=MAX_LAYERS)
    point_out_dim: int = Field(64, gt=0, le=MAX_WIDTH)
    state_hidden: int = Field(64, gt=0, le=MAX_WIDTH)
    state_out_dim: int = Field(64, gt=0, le=MAX_WIDTH)
    observation: Observation = "point_cloud"
    image_width: int = Field(16, ge=4, le=64)  # ResNet-18 stage widths: x (1, 2, 4, 8)
    image_keypoints: int = Field(32, gt=0, le=MAX_WIDTH)  # spatial-softmax keypoints

    @field_validator("point_hidden")
    @classmethod
    def _non_empty(cls, v: tuple[int, ...]) -> tuple[int, ...]:
        if not v or any(d <= 0 for d in v):
            raise ValueError("point_hidden must be a non-empty list of positive widths")
        return v


class UNetConfig(_Versioned):
    """ConditionalUnet1D (Diffusion Policy / DP3).

    The defaults are DP3's ``conditional_unet1d.py``: two residual blocks per level, two mid
    blocks, FiLM in every block. SimpleDP3 (``simple_conditional_unet1d.py``) is the same network
    with ``blocks_per_level: 1`` and ``mid_blocks: 1``; its switches ``use_down_condition`` /
    ``use_mid_condition`` / ``use_up_condition`` and ``condition_type`` (``film``: per-channel
    scale and bias; ``add``: a per-channel bias only) are fields here too, so SimpleDP3 is a
    variant diff (core_policy.variants, ``simple_dp3``), not a copied network.
    """

    _LATE_FIELDS: ClassVar[tuple[str, ...]] = (
        "blocks_per_level",
        "mid_blocks",
        "condition_type",
        "use_down_condition",
        "use_mid_condition",
        "use_up_condition",
    )

    down_dims: tuple[Width, ...] = Field((512, 1024, 2048), max_length=8)
    kernel_size: int = Field(5, gt=0, le=63)
    n_groups: int = Field(8, gt=0, le=MAX_WIDTH)
    step_embed_dim: int = Field(128, gt=0, le=MAX_WIDTH)
    blocks_per_level: int = Field(2, ge=1, le=MAX_LAYERS)
    mid_blocks: int = Field(2, ge=1, le=MAX_LAYERS)
    condition_type: Literal["film", "add"] = "film"
    use_down_condition: bool = True
    use_mid_condition: bool = True
    use_up_condition: bool = True

    @model_validator(mode="after")
    def _groups_divide(self) -> UNetConfig:
        if not self.down_dims:
            raise ValueError("down_dims must not be empty")
        if self.kernel_size % 2 == 0:
            raise ValueError(f"kernel_size must be odd to keep the horizon, got {self.kernel_size}")
        for d in self.down_dims:
            if d % self.n_groups:
                raise ValueError(
                    f"every down_dims entry must be divisible by n_groups={self.n_groups}, got {d}"
                )
        if self.step_embed_dim % 2:
            raise ValueError("step_embed_dim must be even (sinusoidal embedding)")
        return self


class HorizonConfig(_Strict):
    """Observation window N, prediction horizon H, executed actions n_a (from index N-1)."""

    n_obs: int = Field(3, ge=1, le=256)
    horizon: int = Field(8, ge=1, le=1024)
    n_action: int = Field(6, ge=1, le=1024)


class DiffusionConfig(_Strict):
    """Noise schedule; built with diffusers' DDPM (training) / DDIM (inference) schedulers."""

    train_steps: int = Field(100, ge=1, le=MAX_DIFFUSION_STEPS)
    inference_steps: int = Field(10, ge=1, le=MAX_DIFFUSION_STEPS)
    beta_schedule: Literal["squaredcos_cap_v2", "linear", "scaled_linear"] = "squaredcos_cap_v2"
    prediction_type: Literal["sample", "epsilon"] = "sample"
    clip_sample: bool = True

    @model_validator(mode="after")
    def _steps(self) -> DiffusionConfig:
        if self.inference_steps > self.train_steps:
            raise ValueError(
                f"inference_steps ({self.inference_steps}) must not exceed "
                f"train_steps ({self.train_steps})"
            )
        return self


Injection = Literal["bottleneck", "all_blocks", "cross_attention", "none"]


class TrendConfig(_Strict):
    """Movement Trend Guidance pathway (paper, Method section)."""

    enabled: bool = True
    offsets: tuple[Annotated[int, Field(le=MAX_STEPS)], ...] = Field((5, 10, 15, 20), max_length=64)
    lambda_future: float = Field(1.0, ge=0.0)
    hidden_dim: int = Field(256, gt=0, le=MAX_WIDTH)
    latent_dim: int = Field(256, gt=0, le=MAX_WIDTH)
    psi_dim: int = Field(64, gt=0, le=MAX_WIDTH)
    predictor: Literal["mlp", "diffusion"] = "mlp"
    predictor_diffusion_steps: int = Field(50, ge=2, le=MAX_DIFFUSION_STEPS)
    input_norm: bool = True
    # Mixed training: the shared task embedding also enters F_phi, so one trend encoder can tell
    # tasks' interaction semantics apart (paper). No effect without a task embedding (per task).
    task_conditioned: bool = True
    conditioning: Literal["latent", "explicit_points"] = "latent"
    injection: Injection = "bottleneck"
    gate_bias: float = -2.0
    attn_heads: int = Field(8, ge=1, le=1024)

    @field_validator("offsets")
    @classmethod
    def _offsets(cls, v: tuple[int, ...]) -> tuple[int, ...]:
        if not v:
            raise ValueError("offsets must not be empty")
        if any(o <= 0 for o in v):
            raise ValueError(f"offsets must be positive frame counts, got {list(v)}")
        if len(set(v)) != len(v):
            raise ValueError(f"offsets must be distinct, got {list(v)}")
        return tuple(sorted(v))

    @model_validator(mode="after")
    def _gate_bias(self) -> TrendConfig:
        if self.injection in ("bottleneck", "all_blocks") and self.gate_bias >= 0:
            raise ValueError(f"gate_bias must be negative (paper), got {self.gate_bias}")
        return self


class TaskEmbeddingConfig(_Strict):
    """Learned task embedding for mixed multi-task training (0 tasks disables it)."""

    n_tasks: int = Field(0, ge=0, le=10_000)
    dim: int = Field(64, gt=0, le=MAX_WIDTH)


class ACTConfig(_Strict):
    """ACT (Zhao et al. 2023): a CVAE transformer encoder-decoder over action chunks.

    Published values (ACT paper, Table of hyper-parameters): d_model 512, 8 heads, 4 encoder
    layers, 7 decoder layers, feed-forward 3200, dropout 0.1, style latent 32, KL weight 10,
    a 4-layer CVAE encoder, temporal-ensembling weight k = 0.01. These defaults are those values;
    the CPU specs (specs/act.yaml) scale the widths and depths down and say so. The chunk is the
    policy's own horizon H (ACT used k = 100 at 50 Hz; here the chunk is the same window DP3
    predicts, so both backbones see the same data, sampler and receding-horizon protocol).
    """

    d_model: int = Field(512, gt=0, le=MAX_WIDTH)
    n_heads: int = Field(8, ge=1, le=1024)
    enc_layers: int = Field(4, ge=1, le=MAX_LAYERS)
    dec_layers: int = Field(7, ge=1, le=MAX_LAYERS)
    cvae_layers: int = Field(4, ge=1, le=MAX_LAYERS)
    ff_dim: int = Field(3200, gt=0, le=MAX_WIDTH)
    dropout: float = Field(0.1, ge=0.0, lt=1.0)
    latent_dim: int = Field(32, gt=0, le=MAX_WIDTH)
    kl_weight: float = Field(10.0, ge=0.0)
    # Temporal ensembling (ACT, section IV): query every step (horizon.n_action = 1) and average
    # every chunk's prediction for the current step with weights exp(-k * i), i = 0 the oldest.
    temporal_ensemble: bool = False
    ensemble_k: float = Field(0.01, ge=0.0)

    @model_validator(mode="after")
    def _heads_divide(self) -> ACTConfig:
        if self.d_model % self.n_heads:
            raise ValueError(f"act.n_heads ({self.n_heads}) must divide d_model ({self.d_model})")
        return self


Backbone = Literal["unet", "act"]


class PolicyConfig(_Versioned):
    """The one policy. ``backbone`` picks the action generator: DP3's diffusion UNet (default) or
    ACT's CVAE transformer; encoders, normalizer, task embedding and trend pathway are shared.
    ``backbone`` and ``act`` are late fields (see _Versioned): UNet configs keep their run keys,
    and ``act`` is dumped only for the ACT backbone (a UNet's dump never carries ACT sizes).

    ``fast_kernels`` (late too) picks the GEMM convolutions and the critical-point PointNet
    backward on CPU (core_policy.kernels) or, False, torch's plain kernels everywhere. The two
    round differently, so a False run is other numbers and is keyed apart (dumped); the default
    stays out of the dump, so every run keyed before the field keeps its key.
    """

    _LATE_FIELDS: ClassVar[tuple[str, ...]] = ("backbone", "act", "fast_kernels")

    def _omitted(self, name: str) -> bool:
        # ``act`` only configures the ACT backbone: a UNet run's identity must not depend on it
        # (a base that sizes ACT for its ACT variants leaves its UNet variants' keys alone).
        return (name == "act" and self.backbone == "unet") or super()._omitted(name)

    backbone: Backbone = "unet"
    act: ACTConfig = ACTConfig()
    encoder: EncoderConfig = EncoderConfig()
    unet: UNetConfig = UNetConfig()
    horizon: HorizonConfig = HorizonConfig()
    diffusion: DiffusionConfig = DiffusionConfig()
    trend: TrendConfig = TrendConfig()
    task_embedding: TaskEmbeddingConfig = TaskEmbeddingConfig()
    n_points: int = Field(512, ge=1, le=MAX_POINTS)
    state_dim: int = Field(9, ge=1, le=MAX_WIDTH)
    action_dim: int = Field(4, ge=1, le=MAX_WIDTH)
    fast_kernels: bool = True

    @model_validator(mode="after")
    def _consistent(self) -> PolicyConfig:
        h = self.horizon
        levels = len(self.unet.down_dims)
        factor = 2 ** (levels - 1)
        if self.backbone == "unet" and h.horizon % factor:
            raise ValueError(
                f"horizon.horizon ({h.horizon}) must be divisible by 2**(levels-1) = {factor} "
                f"for unet.down_dims with {levels} levels"
            )
        if h.n_obs > h.horizon:
            raise ValueError(f"horizon.n_obs ({h.n_obs}) must not exceed horizon ({h.horizon})")
        if h.n_obs - 1 + h.n_action > h.horizon:
            raise ValueError(
                f"horizon.n_action ({h.n_action}) starting at index n_obs-1 ({h.n_obs - 1}) "
                f"runs past horizon ({h.horizon})"
            )
        t = self.trend
        if self.backbone == "act":
            if t.enabled and t.injection in ("all_blocks", "cross_attention"):
                raise ValueError(
                    f"trend.injection {t.injection!r} is a UNet placement; ACT takes the trend "
                    "as one extra condition token (use bottleneck or none)"
                )
            if self.act.temporal_ensemble and h.n_action != 1:
                raise ValueError(
                    "act.temporal_ensemble queries the policy every step: set horizon.n_action 1"
                )
        elif (
            t.enabled
            and t.injection == "cross_attention"
            and self.unet.down_dims[-1] % t.attn_heads
        ):
            raise ValueError(
                f"trend.attn_heads ({t.attn_heads}) must divide the bottleneck width "
                f"{self.unet.down_dims[-1]}"
            )
        return self

    @property
    def n_targets(self) -> int:
        """Scalars predicted by G_omega: K offsets x 2 gripper slots x (xyz + gripper)."""
        return len(self.trend.offsets) * 2 * 4


Precision = Literal["fp32", "bf16"]


class TrainConfig(_Versioned):
    """Optimisation and data settings of one run.

    ``precision`` (a late field, see _Versioned): ``bf16`` autocasts the training step to
    bfloat16 on the run's device (meant for CUDA; parameters, gradients and optimizer stay fp32);
    the default ``fp32`` stays out of the dump, so every run keyed before the field keeps its
    key, and ``bf16`` is other numbers, keyed apart. ``bf16: true`` is the older spelling of the
    same autocast (always dumped); ``autocast_bf16`` is what the step reads.
    """

    _LATE_FIELDS: ClassVar[tuple[str, ...]] = ("precision",)

    epochs: int = Field(100, ge=1, le=MAX_EPOCHS)
    batch_size: int = Field(128, ge=1, le=MAX_BATCH)
    lr: float = Field(1e-4, gt=0)
    betas: tuple[float, float] = (0.95, 0.999)
    weight_decay: float = Field(1e-6, ge=0)
    warmup_steps: int = Field(500, ge=0, le=100_000_000)
    ema_power: float = Field(0.75, gt=0)
    ema_max: float = Field(0.9999, gt=0, le=1)
    use_ema: bool = True
    grad_clip: float | None = Field(None, gt=0)
    anchor_stride: int = Field(1, ge=1, le=MAX_STEPS)
    num_threads: int = Field(
        0, ge=0, le=1024, description="torch threads; 0 = leave torch's default"
    )
    bf16: bool = False
    seed: int = Field(0, ge=0, le=MAX_SEED)
    precision: Precision = "fp32"

    @property
    def autocast_bf16(self) -> bool:
        """Whether the training step runs under bf16 autocast (either spelling)."""
        return self.bf16 or self.precision == "bf16"


class EvalConfig(_Strict):
    every_epochs: int = Field(10, ge=1, le=MAX_EPOCHS)
    episodes: int = Field(10, ge=1, le=10_000)
    seed: int = Field(
        100_000, ge=0, le=MAX_SEED, description="first evaluation seed; episode i uses seed + i"
    )
    max_steps: int = Field(300, ge=1, le=MAX_STEPS)
    n_envs: int = Field(10, ge=1, le=1024, description="environments stepped in lockstep per batch")


class RecordConfig(_Strict):
    """Which evaluated episodes are rendered to video (core_policy.record): the first
    ``episodes`` of the first eval seed, per task, at the last evaluation or at every one.

    Watching only: recording reads the simulator and never steps it, so it changes no evaluated
    outcome and is never part of a run's identity (the spec's eval protocol leaves it out of
    every dump, hence out of every run key).
    """

    episodes: int = Field(2, ge=0, le=1_000, description="episodes recorded per task; 0: none")
    when: Literal["last", "every"] = "last"
