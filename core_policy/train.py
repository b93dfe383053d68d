"""One readable training loop. It knows nothing of trackers: metrics go to a ``log`` callback,
evaluation plugs in through ``on_epoch_end``, and checkpoints make any interruption resumable.
"""

from __future__ import annotations

import contextlib
import copy
import random
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from diffusers.optimization import get_cosine_schedule_with_warmup
from rich.progress import Progress

# UnsafeCheckpointError is re-exported: callers catch it as core_policy.train's.
from core_policy.checkpoint import (  # noqa: F401
    CHECKPOINT_NAME,
    Checkpointer,
    RecordHook,
    UnsafeCheckpointError,
    load_checkpoint_state,
    module_device,
    restore_rng_state,
    rng_state,
)
from core_policy.config import PolicyConfig, TrainConfig
from core_policy.data import ReplayBuffer, WindowSampler, iterate_batches
from core_policy.ema import LerpEMAModel
from core_policy.policy import MTGPolicy
from core_policy.streams import StepDraws, init_parameters

LogFn = Callable[[dict[str, float], int], None]
EpochHook = Callable[[int, MTGPolicy], dict[str, float] | None]
# Called as hook(epoch, path) right after the checkpoint of ``epoch`` is written at ``path``:
# a caller keeping run state elsewhere (an object store) copies it out from here.
CheckpointHook = Callable[[int, Path], None]

# Batches the data path prepares ahead of the step (core_policy.data.iterate_batches) when
# train() is not told: two on a GPU (pinned, copied asynchronously), none on the CPU, where the
# step already keeps every core busy and a gathering thread only competes with it
# (bench/data_throughput.py measured both). Either way the batches are the same.
PREFETCH_CUDA = 2
PREFETCH_CPU = 0


def default_prefetch(device: str) -> int:
    """How many batches ``train()`` prepares ahead on ``device`` by default."""
    return PREFETCH_CUDA if torch.device(device).type == "cuda" else PREFETCH_CPU


@dataclass
class TrainResult:
    epochs: int  # epochs completed in total (including those before a resume)
    metrics: dict[str, float]  # last epoch's mean training metrics (+ hook results)
    policy: MTGPolicy  # EMA weights when enabled, in eval mode
    checkpoint: Path | None
    resumed_from_epoch: int  # 0 when trained from scratch


def build_sampler(
    policy_cfg: PolicyConfig, train_cfg: TrainConfig, buffer: ReplayBuffer
) -> WindowSampler:
    h = policy_cfg.horizon
    return WindowSampler(
        buffer, h.n_obs, h.horizon, h.n_action, policy_cfg.trend.offsets, train_cfg.anchor_stride,
        images=policy_cfg.encoder.observation == "image",
    )  # fmt: skip


def fit_policy(policy_cfg: PolicyConfig, buffer: ReplayBuffer) -> MTGPolicy:
    """A fresh policy whose normalizer is fit on the whole replay buffer (actions, states, xyz)."""
    policy = MTGPolicy(policy_cfg)
    policy.normalizer.fit(
        {"action": buffer.action, "state": buffer.state, "point_cloud": buffer.point_cloud}
    )
    return policy


def _seed_everything(seed: int) -> None:
    random.seed(seed)
    np.random.seed(seed)
    torch.manual_seed(seed)


def train(
    policy_cfg: PolicyConfig,
    train_cfg: TrainConfig,
    dataset_path: str | Path,
    *,
    checkpoint_dir: str | Path | None = None,
    log: LogFn | None = None,
    on_epoch_end: EpochHook | None = None,
    progress: bool = False,
    device: str = "cpu",
    checkpoint_every: int = 1,
    on_checkpoint: CheckpointHook | None = None,
    prefetch: int | None = None,
    record_checkpoint: RecordHook | None = None,
    on_resume: EpochHook | None = None,
) -> TrainResult:
    """Train ``policy_cfg`` on the zarr at ``dataset_path``; resume from ``checkpoint_dir``.

    ``prefetch``: batches prepared ahead of the step by a background thread (None: the
    device's default, ``default_prefetch``; 0: the plain path). It changes no number: the same
    batches reach the step in the same order. ``record_checkpoint(epoch, sha256)``: called
    once each new checkpoint is durable, before it becomes the latest (the caller's journal).
    ``on_resume(epoch, policy)``: called once after resuming from the checkpoint of ``epoch``,
    before training goes on. A checkpoint is written before its epoch's ``on_epoch_end``, so an
    attempt stopped in that hook (an evaluation) left it undone; the caller knows whether it
    was (its journal), and redoes it here.
    """
    if prefetch is None:
        prefetch = default_prefetch(device)
    if train_cfg.num_threads:
        torch.set_num_threads(train_cfg.num_threads)
    _seed_everything(train_cfg.seed)
    buffer = ReplayBuffer.load(dataset_path, images=policy_cfg.encoder.observation == "image")
    sampler = build_sampler(policy_cfg, train_cfg, buffer)
    # Initial weights keyed by (seed, module path): a module two variants share starts equal.
    policy = init_parameters(fit_policy(policy_cfg, buffer), train_cfg.seed).to(device)
    ema_policy = copy.deepcopy(policy).eval() if train_cfg.use_ema else None
    steps_per_epoch = -(-len(sampler) // train_cfg.batch_size)
    step = make_train_step(
        policy, train_cfg, total_steps=steps_per_epoch * train_cfg.epochs, device=device
    )
    ema = step.ema
    ckpt = Checkpointer(Path(checkpoint_dir) if checkpoint_dir else None, record_checkpoint)
    start_epoch = _restore(ckpt.load(), policy, step)

    metrics: dict[str, float] = {}
    if start_epoch and on_resume is not None:  # what the interrupted attempt left undone
        with kept_rng_state():
            metrics.update(on_resume(start_epoch, _eval_copy(policy, ema_policy, ema)) or {})
    bar = Progress(disable=not progress, transient=True)
    task = bar.add_task("train", total=train_cfg.epochs, completed=start_epoch)
    with bar:
        for epoch in range(start_epoch + 1, train_cfg.epochs + 1):
            metrics = _train_epoch(step, sampler, train_cfg, epoch, device, prefetch)
            if log is not None:
                log(metrics, epoch)
            # The checkpoint first, then the epoch's evaluation: a run stopped while evaluating
            # resumes here and redoes only the evaluation (``on_resume``), not the epochs since
            # the previous checkpoint. The hook runs on the training RNG streams saved and
            # restored, so whether it ran, ran twice or drew any number, training goes on
            # exactly as an uninterrupted run does.
            if epoch % checkpoint_every == 0 or epoch == train_cfg.epochs:
                ckpt.save(epoch, _state(policy, step, policy_cfg))
                if on_checkpoint is not None and ckpt.path is not None:
                    on_checkpoint(epoch, ckpt.path)
            if on_epoch_end is not None:
                with kept_rng_state():
                    metrics.update(on_epoch_end(epoch, _eval_copy(policy, ema_policy, ema)) or {})
            bar.update(task, advance=1, description=f"epoch {epoch} loss {metrics['loss']:.4f}")

    final = _eval_copy(policy, ema_policy, ema)
    return TrainResult(train_cfg.epochs, metrics, final, ckpt.path, start_epoch)


@contextlib.contextmanager
def kept_rng_state() -> Iterator[None]:
    """Run a block on the torch RNG streams training uses, put back as they were after it."""
    state = rng_state()
    try:
        yield
    finally:
        restore_rng_state(state)


def _restore(state: dict[str, Any] | None, policy: MTGPolicy, step: TrainStep) -> int:
    """Load a checkpoint into the policy and the step's optimizer, schedule and EMA; the epoch
    to continue after (0 without a checkpoint).

    The state was read onto the CPU whatever device wrote it. The model's tensors are copied
    into parameters already on the run's device and the optimizer moves its state to its
    parameters' device itself, but the EMA shadow copies are replaced by the loaded CPU
    tensors: they are moved to the model's device here, or the first EMA step of a GPU run
    would mix CPU and CUDA tensors.
    """
    if state is None:
        return 0
    policy.load_state_dict(state["model"])
    step.optimizer.load_state_dict(state["optimizer"])
    step.lr_scheduler.load_state_dict(state["lr_scheduler"])
    if step.ema is not None and state.get("ema") is not None:
        step.ema.load_state_dict(state["ema"])
        step.ema.to(device=module_device(policy))
    restore_rng_state(state)
    return int(state["epoch"])


def _state(policy: MTGPolicy, step: TrainStep, policy_cfg: PolicyConfig) -> dict[str, Any]:
    """Everything a checkpoint holds besides the epoch and the RNG (see core_policy.checkpoint)."""
    return {
        "model": policy.state_dict(),
        "optimizer": step.optimizer.state_dict(),
        "lr_scheduler": step.lr_scheduler.state_dict(),
        "ema": step.ema.state_dict() if step.ema is not None else None,
        "policy_config": policy_cfg.model_dump(mode="json"),
    }


def _train_epoch(
    step: TrainStep,
    sampler: WindowSampler,
    cfg: TrainConfig,
    epoch: int,
    device: str,
    prefetch: int = 0,
) -> dict[str, float]:
    """One pass over the windows; the mean of each step metric, and the learning rate."""
    step.policy.train()
    # The data order depends only on (seed, epoch), so a resumed run sees the same batches.
    rng = np.random.default_rng([cfg.seed, epoch])
    sums: dict[str, float] = {}
    n_batches = 0
    on_cuda = torch.device(device).type == "cuda"
    batches = iterate_batches(sampler, cfg.batch_size, rng, prefetch=prefetch, pin_memory=on_cuda)
    with contextlib.closing(batches):  # stops the prefetch thread, even on an error
        for batch in batches:
            try:
                batch_metrics = step(batch_to_device(batch, device))
            except FloatingPointError as err:
                raise FloatingPointError(f"{err} at epoch {epoch}") from None
            for k, v in batch_metrics.items():
                sums[k] = sums.get(k, 0.0) + v
            n_batches += 1
    metrics = {k: v / max(n_batches, 1) for k, v in sums.items()}
    metrics["lr"] = step.lr_scheduler.get_last_lr()[0]
    return metrics


class TrainStep:
    """One optimisation step exactly as ``train()`` takes it: loss, backward, (clip), AdamW step,
    learning-rate schedule, EMA update. Built by ``make_train_step``; ``step(batch) -> metrics``.

    Speed without changing the maths (see tests/core_policy/test_train_step.py): AdamW's fused
    CPU/GPU kernel instead of the per-parameter loop, and diffusers' EMA (its schedule and state,
    core_policy.ema) with its update as one in-place ``lerp_`` per parameter instead of two ops
    and a temporary.
    Both compute the same update as the plain versions, up to float rounding.
    """

    def __init__(
        self,
        policy: MTGPolicy,
        train_cfg: TrainConfig,
        total_steps: int,
        device: str = "cpu",
        *,
        fused: bool = True,
        foreach_ema: bool = True,
    ) -> None:
        self.policy = policy
        self.cfg = train_cfg
        self.params = list(policy.parameters())  # all of them, in order: checkpoints index them
        self.optimizer = torch.optim.AdamW(
            self.params,
            lr=train_cfg.lr,
            betas=train_cfg.betas,
            weight_decay=train_cfg.weight_decay,
            fused=fused or None,
        )
        self.lr_scheduler = get_cosine_schedule_with_warmup(
            self.optimizer, train_cfg.warmup_steps, total_steps
        )
        if foreach_ema:
            ema_class: Any = LerpEMAModel
        else:  # the reference: diffusers' own class (its import costs ~1.9 s of CPU)
            from diffusers.training_utils import EMAModel as ema_class
        self.ema = (
            ema_class(
                self.params,
                decay=train_cfg.ema_max,
                min_decay=0.0,
                use_ema_warmup=True,
                inv_gamma=1.0,
                power=train_cfg.ema_power,
                foreach=False,
            )
            if train_cfg.use_ema
            else None
        )
        # bf16 autocast on the run's device type (train.precision: bf16, or the older
        # train.bf16 switch): matmuls and convolutions in bf16, parameters and optimizer in fp32.
        self.autocast = (
            torch.autocast(device_type=torch.device(device).type, dtype=torch.bfloat16)
            if train_cfg.autocast_bf16
            else contextlib.nullcontext()
        )

    def __call__(self, batch: dict[str, Any]) -> dict[str, float]:
        # This step's random numbers, keyed by (run seed, purpose, step): the same in every
        # variant of the seed wherever it has the same parts, and in a resumed run (the
        # schedule's step count is restored with it). core_policy.streams.
        draws = StepDraws(self.cfg.seed, self.lr_scheduler.last_epoch)
        with self.autocast:
            loss, metrics = self.policy.compute_loss(batch, draws)
        if not torch.isfinite(loss):
            raise FloatingPointError(f"non-finite loss {float(loss.detach())}")
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        if self.cfg.grad_clip:
            torch.nn.utils.clip_grad_norm_(self.params, self.cfg.grad_clip, foreach=True)
        self.optimizer.step()
        self.lr_scheduler.step()
        if self.ema is not None:
            self.ema.step(self.params)
        return metrics


def make_train_step(
    policy: MTGPolicy,
    train_cfg: TrainConfig,
    total_steps: int | None = None,
    device: str = "cpu",
    **options: bool,
) -> TrainStep:
    """The per-step callable ``train()`` uses. ``total_steps`` sets the cosine schedule's length
    (``train()`` passes batches per epoch x epochs); without it the schedule spans
    ``train_cfg.epochs`` x 1000 steps, enough for timing and tests. ``options``: ``fused``,
    ``foreach_ema`` (False gives the plain reference path).
    """
    if total_steps is None:
        total_steps = train_cfg.epochs * 1000
    return TrainStep(policy, train_cfg, total_steps, device, **options)


def _eval_copy(
    policy: MTGPolicy, ema_policy: MTGPolicy | None, ema: LerpEMAModel | None
) -> MTGPolicy:
    """The weights evaluation uses: the EMA copy (with the live buffers) when EMA is on."""
    if ema_policy is None or ema is None:
        return policy.eval()
    ema_policy.load_state_dict(policy.state_dict())
    ema.copy_to(ema_policy.parameters())
    return ema_policy.eval()


def batch_to_device(batch: dict[str, Any], device: str) -> dict[str, Any]:
    """The batch on ``device``; from pinned memory the copy is asynchronous (``non_blocking``),
    ordered on the current stream before the step's kernels that read it."""
    if device == "cpu":
        return batch
    return {
        k: batch_to_device(v, device) if isinstance(v, dict) else v.to(device, non_blocking=True)
        for k, v in batch.items()
    }


def load_policy(checkpoint: str | Path, use_ema: bool = True) -> MTGPolicy:
    """Rebuild the evaluation policy (EMA weights when saved) from a checkpoint file."""
    state = load_checkpoint_state(checkpoint)
    policy = MTGPolicy(PolicyConfig.model_validate(state["policy_config"]))
    policy.load_state_dict(state["model"])
    if use_ema and state.get("ema") is not None:
        ema = LerpEMAModel(policy.parameters())
        ema.load_state_dict(state["ema"])
        ema.copy_to(policy.parameters())
    return policy.eval()
