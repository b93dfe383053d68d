"""Expert demonstrations: scripted-expert rollouts -> successful episodes only.

Simulator-agnostic: it needs an EpisodeEnv per task and an expert mapping the simulator's raw
observation to an action. Choices, and why:
- only episodes where the expert succeeded at some step are kept (DP3 keeps successes only); a
  failed attempt is retried with the next seed, up to a bounded number of attempts;
- an episode stops `post_success_steps` steps after its first success instead of running to the
  step limit. DP3 records full 200-step episodes (and asks for >= 5 successful steps), so most of
  its frames show an arm idling at the goal; stopping shortly after success keeps demos 2-5x
  shorter, the dataset and training epochs cheaper, and still shows the goal being held. The MTG
  future targets of the last frames are clipped to the episode's last frame;
- episode seeds are 1e9 + 1e5 * seed + attempt: reproducible and disjoint from evaluation seeds
  (EvalConfig.seed + i, 1e5 by default), so the policy is never evaluated on a training state.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
from rich.progress import Progress

from core_policy.envs.replay_zarr import Episode
from core_policy.evaluate import EpisodeEnv, Frame

# Bump when anything here, or how a benchmark's env turns a seed into an initial state, changes
# the generated data. 2: MetaWorld episodes reset one env from a seeded random vector (no rebuild).
GENERATOR_VERSION = 2
_SEED_BASE = 1_000_000_000
_SEED_STRIDE = 100_000

ExpertFn = Callable[[np.ndarray], np.ndarray]  # raw simulator obs (D_raw,) -> action (A,)


def demo_seed(seed: int, attempt: int) -> int:
    """Environment seed of demo attempt `attempt` for dataset seed `seed`."""
    if not 0 <= seed < 40_000:
        raise ValueError(f"dataset seed must be in [0, 40000), got {seed}")
    if not 0 <= attempt < _SEED_STRIDE:
        raise ValueError(f"too many demo attempts ({attempt})")
    return _SEED_BASE + _SEED_STRIDE * seed + attempt


def demo_seed_block(seed: int) -> tuple[int, int]:
    """(first, last) environment seed any demo attempt of dataset seed `seed` may use."""
    return demo_seed(seed, 0), demo_seed(seed, _SEED_STRIDE - 1)


def expert_episode(
    env: EpisodeEnv,
    expert: ExpertFn,
    seed: int,
    task_index: int,
    max_steps: int,
    post_success_steps: int,
) -> Episode | None:
    """Roll the expert out from `seed`; the recorded episode, or None if it never succeeded."""
    frame = env.reset(seed)
    frames: list[Frame] = []
    actions: list[np.ndarray] = []
    first_success: int | None = None
    for step in range(1, max_steps + 1):
        action = np.asarray(expert(frame.raw), dtype=np.float32)  # (A,)
        frames.append(frame)
        actions.append(action)
        frame, success = env.step(action)
        if success and first_success is None:
            first_success = step
        if first_success is not None and step >= first_success + post_success_steps:
            break
    if first_success is None:
        return None
    rendered = all(f.image is not None for f in frames)
    return Episode(
        point_cloud=np.stack([f.point_cloud for f in frames]),  # (T, P, 3)
        state=np.stack([f.state for f in frames]),  # (T, D_s)
        action=np.stack(actions),  # (T, A)
        ee_pose=np.stack([f.ee_pose for f in frames]),  # (T, 2, 4)
        task_index=task_index,
        seed=seed,
        image=np.stack([f.image for f in frames]) if rendered else None,  # (T, H, W, 3) uint8
    )


def collect_demos(
    tasks: Sequence[str],
    n_demos: int,
    seed: int,
    make_env: Callable[[str], EpisodeEnv],
    make_expert: Callable[[str], ExpertFn],
    *,
    max_steps: int,
    post_success_steps: int,
    max_attempts: int,
    progress: bool = True,
) -> tuple[list[Episode], dict[str, dict[str, Any]]]:
    """n_demos successful expert episodes per task (task i gets task_index i) and per-task stats."""
    if n_demos < 1:
        raise ValueError(f"n_demos must be >= 1, got {n_demos}")
    episodes: list[Episode] = []
    stats: dict[str, dict[str, Any]] = {}
    with Progress(disable=not progress) as bar:
        job = bar.add_task("expert demos", total=len(tasks) * n_demos)
        for task_index, task in enumerate(tasks):
            env, expert = make_env(task), make_expert(task)
            kept: list[Episode] = []
            attempt = 0
            try:
                while len(kept) < n_demos:
                    if attempt >= max_attempts:
                        raise RuntimeError(
                            f"{task}: the expert succeeded in only {len(kept)} of {attempt} "
                            f"attempts (seeds {demo_seed(seed, 0)}..{demo_seed(seed, attempt - 1)}"
                            f", {max_steps} steps each); need {n_demos}. Raise max_attempts_factor "
                            f"or drop this task."
                        )
                    bar.update(job, description=f"{task} (attempt {attempt + 1})")
                    ep = expert_episode(
                        env,
                        expert,
                        demo_seed(seed, attempt),
                        task_index,
                        max_steps,
                        post_success_steps,
                    )
                    attempt += 1
                    if ep is not None:
                        kept.append(ep)
                        bar.advance(job)
            finally:
                env.close()
            lengths = [e.action.shape[0] for e in kept]
            stats[task] = {
                "attempts": attempt,
                "kept": len(kept),
                "mean_length": float(np.mean(lengths)),
            }
            episodes.extend(kept)
    return episodes, stats
