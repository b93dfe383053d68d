"""Batched receding-horizon evaluation: closed-loop rollouts -> one record per episode.

Protocol (DP3's, made explicit):
- the policy sees the last `n_obs` frames; at episode start the history is the first frame
  repeated (DP3's MultiStepWrapper), so the first call already has a full window;
- it returns n_a actions, all of which are executed before it is asked again;
- success = the task succeeded at any step within max_steps ("ever succeeded": MetaWorld's
  info["success"] at the last step is often 0 after an earlier success). An episode stops at its
  first success, which changes no outcome and saves the remaining steps;
- episode i uses environment seed `seed + i`, so every variant meets the same initial states
  (paired comparisons).

Batching: B environments run in lockstep and the policy is called once per replanning step on
all of them. A finished slot takes the next pending seed at the next replanning step. Because each
episode's trajectory depends only on its seed and on the policy's per-sample output, batched and
one-at-a-time evaluation give the same records for a deterministic, batch-independent policy.
"""

from __future__ import annotations

import inspect
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np
from rich.progress import Progress

from core_policy.config import EvalConfig

RAW_OBS_KEY = "raw_obs"
# (B, 2) [episode seed, steps taken so far]: lets a stochastic policy draw its noise per episode
# and replanning step, so batching cannot change an episode and every variant meets the same
# noise stream (paired evaluation). Policies that do not need it ignore it.
EPISODE_KEY = "episode"
"""Observation key with the simulator's own latest observation, (B, D_raw), sent only to policies
that set `needs_raw_obs = True` (scripted experts); learned policies never see it."""


@dataclass(frozen=True)
class Frame:
    """What one simulator step exposes."""

    point_cloud: np.ndarray | None  # (P, 3) float32; None for a frame no policy will see
    state: np.ndarray  # (D_s,) float32
    ee_pose: np.ndarray  # (2, 4) float32, per gripper slot: tcp xyz + gripper scalar
    raw: np.ndarray  # (D_raw,) float64, the simulator's own observation vector
    image: np.ndarray | None = None  # (H, W, 3) uint8 rendered view, where the env renders one


class EpisodeEnv(Protocol):
    """One environment that can replay any seed; implemented per benchmark."""

    def reset(self, seed: int) -> Frame:
        """Start the episode of `seed` (same seed, same initial state) and return its first frame."""
        ...

    def step(self, action: np.ndarray, observe: bool = True) -> tuple[Frame, bool]:
        """Apply one (A,) action; return the next frame and whether the task is solved now.

        observe=False: the caller will never read this frame's point cloud (it falls outside
        the policy's next window), so an env may skip rendering it (point_cloud None). Envs
        whose step takes no `observe` argument always render.
        """
        ...

    def close(self) -> None:
        """Release simulator resources."""
        ...


PolicyFn = Callable[[dict[str, np.ndarray]], np.ndarray]
"""obs {"point_cloud": (B,N,P,3) f32, "state": (B,N,D_s) f32, ["task_id": (B,) i64]} -> (B,n_a,A)."""


@dataclass(frozen=True)
class EpisodeRecord:
    task: str
    seed: int
    success: bool
    steps: int  # environment steps executed (stops at first success or max_steps)
    first_success_step: int | None  # 1-based step after which success was first reported


class RolloutObserver(Protocol):
    """Watches a rollout without touching it (core_policy.record renders episodes to video).

    Called with the env of the episode's slot after its reset and after each of its steps; an
    observer may read the env (render it) but never step or reset it, so observing changes no
    action, no frame and no outcome.
    """

    def on_reset(self, env: EpisodeEnv, index: int, seed: int, frame: Frame) -> None: ...

    def on_step(self, env: EpisodeEnv, index: int, frame: Frame, success: bool) -> None: ...

    def on_done(self, index: int, record: EpisodeRecord) -> None: ...


def success_rate(records: list[EpisodeRecord]) -> float:
    """Fraction of successful episodes (0.0 for no episodes)."""
    return float(np.mean([r.success for r in records])) if records else 0.0


@dataclass
class _Slot:
    """One running episode inside a batch slot."""

    seed: int
    index: int
    history: deque[Frame]
    steps: int = 0
    first_success: int | None = None
    done: bool = False


def _stack_obs(slots: list[_Slot], task_id: int | None, raw: bool) -> dict[str, np.ndarray]:
    obs = {
        "point_cloud": np.stack([np.stack([f.point_cloud for f in s.history]) for s in slots]),
        "state": np.stack([np.stack([f.state for f in s.history]) for s in slots]),
    }  # (B, N, P, 3), (B, N, D_s)
    obs["point_cloud"] = obs["point_cloud"].astype(np.float32, copy=False)
    obs["state"] = obs["state"].astype(np.float32, copy=False)
    if slots[0].history[-1].image is not None:  # (B, N, H, W, 3) uint8
        obs["image"] = np.stack([np.stack([f.image for f in s.history]) for s in slots])
    if task_id is not None:
        obs["task_id"] = np.full(len(slots), task_id, dtype=np.int64)  # (B,)
    if raw:
        obs[RAW_OBS_KEY] = np.stack([s.history[-1].raw for s in slots])  # (B, D_raw)
    obs[EPISODE_KEY] = np.array([[s.seed, s.steps] for s in slots], dtype=np.int64)  # (B, 2)
    return obs


def _accepts_observe(env: EpisodeEnv) -> bool:
    try:
        return "observe" in inspect.signature(env.step).parameters
    except (TypeError, ValueError):
        return False


def _execute(
    envs: list[EpisodeEnv],
    slots: dict[int, _Slot],
    actions: np.ndarray,
    max_steps: int,
    observer: RolloutObserver | None = None,
) -> None:
    """Step every slot through its (n_a, A) action chunk, stopping at success or max_steps.

    Only the last n_obs frames of a chunk reach the policy's next window, so earlier frames are
    stepped without rendering their point cloud where the env allows it (the same observations,
    at about n_obs / n_a of the camera cost).
    """
    n_a = actions.shape[1]
    lazy = {i: _accepts_observe(envs[i]) for i in slots}
    for k in range(n_a):
        for j, (i, s) in enumerate(slots.items()):
            if s.done:
                continue
            seen = k >= n_a - (s.history.maxlen or 1)  # in the next window
            step = envs[i].step
            frame, success = step(actions[j, k], observe=seen) if lazy[i] else step(actions[j, k])
            s.steps += 1
            s.history.append(frame)
            if success and s.first_success is None:
                s.first_success = s.steps
            s.done = success or s.steps >= max_steps
            if observer is not None:
                observer.on_step(envs[i], s.index, frame, success)


def rollout(
    make_env: Callable[[], EpisodeEnv],
    policy_fn: PolicyFn,
    *,
    task: str,
    n_obs: int,
    episodes: int,
    seed: int,
    max_steps: int,
    n_envs: int = 1,
    task_id: int | None = None,
    progress: bool = False,
    envs: list[EpisodeEnv] | None = None,
    observer: RolloutObserver | None = None,
) -> list[EpisodeRecord]:
    """Run `episodes` episodes (seeds seed..seed+episodes-1) on up to n_envs envs in lockstep.

    envs: already built envs to reuse (at least min(n_envs, episodes)); the caller keeps and
    closes them. Without it, envs are built with make_env and closed at the end.
    observer: told of every reset, step and finished episode (RolloutObserver); it reads only.
    """
    if n_obs < 1 or episodes < 1 or max_steps < 1 or n_envs < 1:
        raise ValueError("n_obs, episodes, max_steps and n_envs must all be >= 1")
    raw = bool(getattr(policy_fn, "needs_raw_obs", False))
    pending = deque(range(episodes))
    owned = envs is None
    n = min(n_envs, episodes)
    if envs is None:
        envs = [make_env() for _ in range(n)]
    elif len(envs) < n:
        raise ValueError(f"rollout needs {n} envs, got {len(envs)}")
    envs = envs[:n]
    running: dict[int, _Slot] = {}  # env index -> its episode, in env order
    records: dict[int, EpisodeRecord] = {}
    with Progress(disable=not progress, transient=True) as bar:
        job = bar.add_task(f"eval {task}", total=episodes)
        try:
            while pending or running:
                for i in range(len(envs)):  # refill free envs at a replanning boundary
                    if i not in running and pending:
                        idx = pending.popleft()
                        first = envs[i].reset(seed + idx)
                        running[i] = _Slot(seed + idx, idx, deque([first] * n_obs, maxlen=n_obs))
                        if observer is not None:
                            observer.on_reset(envs[i], idx, seed + idx, first)
                running = dict(sorted(running.items()))
                batch = list(running.values())
                actions = np.asarray(policy_fn(_stack_obs(batch, task_id, raw)))  # (B, n_a, A)
                if actions.ndim != 3 or actions.shape[0] != len(batch) or actions.shape[1] < 1:
                    raise ValueError(
                        f"policy must return (B={len(batch)}, n_a>=1, A) actions, "
                        f"got shape {actions.shape}"
                    )
                _execute(envs, running, actions, max_steps, observer)
                for i, s in list(running.items()):
                    if s.done:
                        records[s.index] = EpisodeRecord(
                            task, s.seed, s.first_success is not None, s.steps, s.first_success
                        )
                        if observer is not None:
                            observer.on_done(s.index, records[s.index])
                        del running[i]
                        bar.advance(job)
        finally:
            if owned:
                for env in envs:
                    env.close()
    return [records[i] for i in range(episodes)]


class Evaluator:
    """Closed-loop evaluation of one task; built by Benchmark.make_evaluator(task).

    It keeps one env per batch slot across evaluate() calls (an env replays any seed, so
    building one per episode or per call only costs time); close() releases them.
    """

    def __init__(self, task: str, make_env: Callable[[], EpisodeEnv]) -> None:
        self.task = task
        self._make_env = make_env
        self._envs: list[EpisodeEnv] = []

    def close(self) -> None:
        for env in self._envs:
            env.close()
        self._envs = []

    def make_env(self) -> EpisodeEnv:
        """A new env of this task, owned by the caller (core_policy.envs.as_gym wraps one)."""
        return self._make_env()

    def evaluate(
        self,
        policy_fn: PolicyFn,
        *,
        n_obs: int,
        cfg: EvalConfig = EvalConfig(),
        task_id: int | None = None,
        progress: bool = False,
        observer: RolloutObserver | None = None,
    ) -> list[EpisodeRecord]:
        """cfg.episodes episodes from seed cfg.seed on cfg.n_envs lockstep envs (see module doc)."""
        while len(self._envs) < min(cfg.n_envs, cfg.episodes):
            self._envs.append(self._make_env())
        return rollout(
            self._make_env,
            policy_fn,
            task=self.task,
            n_obs=n_obs,
            episodes=cfg.episodes,
            seed=cfg.seed,
            max_steps=cfg.max_steps,
            n_envs=cfg.n_envs,
            task_id=task_id,
            progress=progress,
            envs=self._envs,
            observer=observer,
        )


def torch_policy_fn(policy: Any, generator_seed: int | None = None) -> PolicyFn:
    """Wrap a torch policy with `predict_action(obs: dict[str, Tensor]) -> (B, n_a, A) Tensor`.

    numpy obs go to the policy's device; a policy whose ``wants_episode`` is true (ACT's temporal
    ensembling) also gets ``episode``, the (B, 2) [episode seed, step] keys. With generator_seed the initial diffusion noise of each
    row is drawn from its own generator seeded by (generator_seed, episode seed, step), so an
    evaluation is reproducible, independent of batching, and leaves the global torch RNG alone.
    """
    import torch

    device = next(policy.parameters()).device
    shape = _noise_shape(policy)

    def policy_fn(obs: dict[str, np.ndarray]) -> np.ndarray:
        skip = (RAW_OBS_KEY, EPISODE_KEY)
        tensors = {k: torch.from_numpy(v).to(device) for k, v in obs.items() if k not in skip}
        kwargs: dict[str, Any] = {}
        if generator_seed is not None and shape is not None and EPISODE_KEY in obs:
            rows = [
                torch.randn(
                    shape,
                    generator=torch.Generator().manual_seed(
                        int(
                            np.random.SeedSequence([generator_seed, *map(int, ep)]).generate_state(
                                1
                            )[0]
                        )
                    ),
                )
                for ep in obs[EPISODE_KEY]
            ]
            kwargs["noise"] = torch.stack(rows).to(device)  # (B, H, A)
        if getattr(policy, "wants_episode", False) and EPISODE_KEY in obs:
            kwargs["episode"] = torch.from_numpy(obs[EPISODE_KEY])  # (B, 2) [seed, step]
        with torch.no_grad():
            actions = policy.predict_action(tensors, **kwargs)
        return actions.float().cpu().numpy()

    return policy_fn


def _noise_shape(policy: Any) -> tuple[int, int] | None:
    """(H, A) of a core_policy diffusion policy; None for policies without that config, and for
    ACT (deterministic: it draws no noise)."""
    cfg = getattr(policy, "cfg", None)
    if cfg is None or not hasattr(cfg, "horizon") or not hasattr(cfg, "action_dim"):
        return None
    if getattr(cfg, "backbone", "unet") != "unet":
        return None
    return (int(cfg.horizon.horizon), int(cfg.action_dim))


def _n_obs_of(policy: Any) -> int:
    if hasattr(policy, "n_obs"):
        return int(policy.n_obs)
    cfg = getattr(policy, "cfg", None)
    if cfg is not None and hasattr(cfg, "horizon"):
        return int(cfg.horizon.n_obs)
    raise ValueError("pass n_obs: the policy has neither .n_obs nor .cfg.horizon.n_obs")


def evaluate(
    evaluator: Evaluator,
    policy: Any,
    cfg: EvalConfig = EvalConfig(),
    *,
    task_id: int | None = None,
    n_obs: int | None = None,
    progress: bool = False,
    observer: RolloutObserver | None = None,
) -> list[EpisodeRecord]:
    """Evaluate a PolicyFn or a torch policy (anything with predict_action) on one task.

    n_obs defaults to the policy's own window (`.n_obs` or `.cfg.horizon.n_obs`). A torch
    policy samples its diffusion noise from a generator seeded with cfg.seed. observer: see
    RolloutObserver (core_policy.record.EpisodeRecorder renders episodes to video).
    """
    window = n_obs if n_obs is not None else _n_obs_of(policy)
    fn = torch_policy_fn(policy, cfg.seed) if hasattr(policy, "predict_action") else policy
    return evaluator.evaluate(
        fn, n_obs=window, cfg=cfg, task_id=task_id, progress=progress, observer=observer
    )
