"""A short calibration of this machine's throughput, for shapes no finished run has measured.

Three kinds of measurement, each cached per machine (``ablate.machine_cache``) and
keyed by what it depends on, so the estimate of a study costs seconds once and nothing after:

- a training step of a model shape (the real ``core_policy.train`` step: loss, backward, fused
  AdamW, schedule, EMA) on a random batch of the run's size, at the run's threads;
- a batched ``predict_action`` of that shape at the evaluation's batch of environments;
- an environment step of each task of the benchmark, through its own evaluator (reset, steps,
  rendering only the frames the next window sees, as evaluation does), with random actions.

Times are process CPU seconds (all threads together), not wall seconds: a calibration that
runs beside a study on a shared machine would otherwise read the study's load as its own cost.
The estimator divides a training step's CPU seconds by the run's threads (assumes they scale;
measured here: 2 threads step ~2x faster than 1). The key holds the machine (host, cores,
processor), torch's version and core_policy's numerics digest: other code, other numbers.
"""

from __future__ import annotations

import json
import os
import platform
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from ablate.code_identity import numerics_digest
from ablate.machine_cache import cache_dir
from core_policy.config import PolicyConfig, TrainConfig
from core_policy.digest import sha256_of

# Timed repetitions, after WARM_UP untimed ones (the first steps of a model pay for allocation
# and kernel selection). The fastest is kept, as timeit does: load on a shared machine (cache
# and memory contention from a study beside it) only ever adds time, by up to 1.5x per step
# here. A call slower than SLOW_S (a paper-scale model on a CPU: ~10 s per training step) is
# timed once after one warm-up: its length already averages out short bursts.
TRAIN_STEPS, PREDICT_CALLS, ENV_STEP_CYCLES, WARM_UP, SLOW_S = 5, 3, 4, 2, 1.0


def fastest_cpu_seconds(call: Callable[[], object], repeats: int, warm_up: int = WARM_UP) -> float:
    """Fewest process CPU seconds of ``call`` over ``repeats`` timed calls after ``warm_up``."""
    t0 = time.process_time()
    call()
    if time.process_time() - t0 > SLOW_S:
        warm_up, repeats = 1, 1
    for _ in range(warm_up - 1):
        call()
    times = []
    for _ in range(repeats):
        t0 = time.process_time()
        call()
        times.append(time.process_time() - t0)
    return min(times)


def machine() -> dict[str, Any]:
    """What makes this machine's throughput its own (part of every calibration key). Read
    without importing torch: a cached estimate costs no torch import."""
    from importlib.metadata import PackageNotFoundError, version

    try:
        torch_version = version("torch")
    except PackageNotFoundError:
        torch_version = "absent"
    return {
        "host": platform.node(),
        "cores": os.cpu_count(),
        "processor": _cpu_model(),
        "torch": torch_version,
    }


def _cpu_model() -> str:
    """The CPU's model name from /proc/cpuinfo (platform.processor() runs `uname -p` in a
    subprocess on Linux, and says only "x86_64" there), else the architecture."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.machine()


class CalibrationCache:
    """key -> seconds, in one JSON file per numerics digest; atomic writes, unreadable = empty."""

    def __init__(self, path: Path | None = None) -> None:
        self.path = path or cache_dir() / f"cost-{numerics_digest()}.json"
        self.machine = machine()

    def key(self, kind: str, what: dict[str, Any]) -> str:
        return f"{kind}:{sha256_of({'machine': self.machine, **what})}"

    def _read(self) -> dict[str, float]:
        try:
            data = json.loads(self.path.read_text())
        except (OSError, ValueError):
            return {}
        return {k: float(v) for k, v in data.items()} if isinstance(data, dict) else {}

    def has(self, kind: str, what: dict[str, Any]) -> bool:
        return self.key(kind, what) in self._read()

    def get_or_measure(
        self, kind: str, what: dict[str, Any], measure: Callable[[], float]
    ) -> float:
        key = self.key(kind, what)
        found = self._read().get(key)
        if found is not None:
            return found
        value = float(measure())
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            fd, tmp = tempfile.mkstemp(dir=self.path.parent, prefix=".cost-")
            with os.fdopen(fd, "w") as f:
                json.dump({**self._read(), key: value}, f, sort_keys=True)
            os.replace(tmp, self.path)
        except OSError:  # a read-only cache: measured, just not kept
            pass
        return value


# Frame size an image policy (encoder.observation image) is timed at: the systems study's. The
# policy's config does not carry the benchmark's image_size; a study at another size is timed
# as if at this one until a finished run measures it.
CALIBRATION_IMAGE_SIZE = 84


def _random_obs(cfg: PolicyConfig, batch: int) -> dict[str, Any]:
    import torch

    n = cfg.horizon.n_obs
    obs = {
        "point_cloud": torch.randn(batch, n, cfg.n_points, 3),
        "state": torch.randn(batch, n, cfg.state_dim),
    }
    if cfg.encoder.observation == "image":  # (B, N, S, S, 3) uint8 frames
        size = CALIBRATION_IMAGE_SIZE
        obs["image"] = torch.randint(0, 256, (batch, n, size, size, 3), dtype=torch.uint8)
    if cfg.task_embedding.n_tasks:
        obs["task_id"] = torch.zeros(batch, dtype=torch.long)
    return obs


def _threads(threads: int) -> Any:
    import contextlib

    import torch

    @contextlib.contextmanager
    def scope() -> Any:
        before = torch.get_num_threads()
        torch.set_num_threads(max(1, threads))
        try:
            yield
        finally:
            torch.set_num_threads(before)

    return scope()


def train_step_seconds(policy: PolicyConfig, train: TrainConfig, threads: int) -> float:
    """CPU seconds of one training step of this shape at ``threads`` (all threads summed)."""
    import torch

    from core_policy.policy import MTGPolicy
    from core_policy.train import make_train_step

    with _threads(threads):
        torch.manual_seed(0)
        model = MTGPolicy(policy)
        step = make_train_step(model, train)
        b = train.batch_size
        batch: dict[str, Any] = {
            "obs": _random_obs(policy, b),
            "action": torch.empty(b, policy.horizon.horizon, policy.action_dim).uniform_(-1, 1),
            "future": torch.randn(b, len(policy.trend.offsets), 2, 4),
        }
        batch["obs"].setdefault("task_id", torch.zeros(b, dtype=torch.long))
        return fastest_cpu_seconds(lambda: step(batch), TRAIN_STEPS)


def predict_seconds(policy: PolicyConfig, batch: int, threads: int) -> float:
    """CPU seconds of one batched predict_action (a replanning call) at ``threads``."""
    import torch

    from core_policy.policy import MTGPolicy

    with _threads(threads), torch.no_grad():
        torch.manual_seed(0)
        model = MTGPolicy(policy).eval()
        obs = _random_obs(policy, batch)
        return fastest_cpu_seconds(lambda: model.predict_action(obs), PREDICT_CALLS)


def env_step_seconds(
    benchmark: str, options: dict[str, Any], task: str, n_obs: int, n_action: int, seed: int
) -> float:
    """CPU seconds of one environment step of ``task`` as evaluation takes it (0.0 for a
    benchmark without evaluator: its runs train without success metrics)."""
    import numpy as np

    from core_policy.config import EvalConfig
    from core_policy.envs import get_benchmark

    bench = get_benchmark(benchmark, **options)
    evaluator = bench.make_evaluator(task)
    if evaluator is None:
        return 0.0
    rng = np.random.default_rng(0)
    action_dim = int(bench.action_dim)

    def random_policy(obs: dict[str, Any]) -> Any:
        return rng.uniform(-1, 1, (len(obs["state"]), n_action, action_dim)).astype(np.float32)

    cfg = EvalConfig.model_validate(
        {"episodes": 1, "n_envs": 1, "max_steps": ENV_STEP_CYCLES * n_action, "seed": seed}
    )
    per_step = []
    try:
        evaluator.evaluate(random_policy, n_obs=n_obs, cfg=cfg)  # builds the env
        for _ in range(2):
            t0 = time.process_time()
            records = evaluator.evaluate(random_policy, n_obs=n_obs, cfg=cfg)
            per_step.append((time.process_time() - t0) / max(1, sum(r.steps for r in records)))
    finally:
        evaluator.close()
    return min(per_step)
