"""The gymnasium door, both ways.

Out: :func:`as_gym` turns any benchmark's episode env (the one its evaluator steps) into a
``gymnasium.Env`` with observations ``{"point_cloud": Box (P, 3), "state": Box (D_s,)}``, so
gymnasium tools (its env checker, wrappers, vectorisation, other RL code) run on exactly the
episodes ablate evaluates: ``reset(seed=s)`` is episode seed s, and without a seed the i-th
reset after ``as_gym(..., seed)`` is episode ``seed + i`` (the evaluation's own numbering).

In: :class:`GymBenchmark` (benchmark name ``gym``) wraps a registered gymnasium id plus a few
functions named ``"module:function"`` (plain strings: they are benchmark options, hence part of
the dataset digest, and reach Ray workers as text):

- ``point_cloud(env, obs) -> (P, 3)``: the cloud the policy sees (required);
- ``state(obs) -> (D_s,)``: the robot state (default: the observation, flattened);
- ``success(obs, reward, terminated, truncated, info) -> bool`` (default: ``info["success"]``
  where the env reports it, else ``terminated and not truncated``);
- ``ee_pose(env, obs) -> (2, 4)``: the trend pathway's future targets (default: zeros, which
  leaves that pathway nothing to predict);
- ``expert(obs) -> action``: the scripted demonstrator ``make_dataset`` rolls out.

so a lab's existing env plugs into a study (``benchmark: {name: gym, options: {env_id: ...,
point_cloud: "my_lab.clouds:from_obs", expert: "my_lab.experts:scripted"}}``) without an
EpisodeEnv written by hand.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, ClassVar

import gymnasium
import numpy as np
from gymnasium import spaces

from core_policy.envs.base import Benchmark, DatasetRef, get_benchmark
from core_policy.envs.demos import GENERATOR_VERSION, collect_demos
from core_policy.envs.replay_zarr import build_cached, digest_of
from core_policy.evaluate import EpisodeEnv, Evaluator, Frame


def load_function(ref: str | Callable[..., Any], option: str) -> Callable[..., Any]:
    """The callable ``"module:attribute"`` names (or ``ref`` itself when already callable)."""
    if callable(ref):
        return ref
    module, _, attr = str(ref).partition(":")
    try:
        target: Any = importlib.import_module(module)
        for part in filter(None, attr.split(".")):
            target = getattr(target, part)
    except Exception as e:
        raise ValueError(
            f"gym benchmark option {option}={ref!r}: cannot import it "
            f"({type(e).__name__}: {e}); give 'module:function'"
        ) from None
    if not callable(target) or not attr:
        raise ValueError(f"gym benchmark option {option}={ref!r} is not a 'module:function'")
    return target


def _default_success(
    obs: Any, reward: float, terminated: bool, truncated: bool, info: dict
) -> bool:
    return bool(info["success"]) if "success" in info else bool(terminated and not truncated)


class GymEpisodeEnv:
    """EpisodeEnv over one gymnasium env: reset(seed) is ``env.reset(seed=seed)``."""

    def __init__(self, bench: GymBenchmark) -> None:
        self._bench = bench
        self._env: gymnasium.Env | None = None
        self._done = False
        self._last: Frame | None = None

    @property
    def env(self) -> gymnasium.Env:
        if self._env is None:
            self._env = self._bench.make_gym_env()
        return self._env

    @property
    def action_space(self) -> spaces.Space:
        return self.env.action_space

    def reset(self, seed: int) -> Frame:
        obs, _ = self.env.reset(seed=int(seed))
        self._done = False
        self._last = self._frame(obs)
        return self._last

    def step(self, action: np.ndarray) -> tuple[Frame, bool]:
        if self._last is None:
            raise RuntimeError("call reset(seed) before step()")
        if self._done:  # the gym episode ended (failure or time limit): the state stays
            return self._last, False
        obs, reward, terminated, truncated, info = self.env.step(np.asarray(action))
        self._done = bool(terminated or truncated)
        self._last = self._frame(obs)
        return self._last, bool(self._bench.success(obs, reward, terminated, truncated, info))

    def render_rgb(self, width: int, height: int) -> np.ndarray:
        """The env's own ``rgb_array`` render, resized (rollout videos)."""
        from PIL import Image

        image = self.env.render()
        if image is None:
            raise RuntimeError(f"{self._bench.env_id} renders no rgb_array frames")
        picture = Image.fromarray(np.asarray(image, dtype=np.uint8)[..., :3])
        return np.asarray(picture.resize((width, height)))

    def close(self) -> None:
        if self._env is not None:
            self._env.close()
        self._env, self._last = None, None

    def _frame(self, obs: Any) -> Frame:
        b = self._bench
        return Frame(
            point_cloud=np.asarray(b.point_cloud(self.env, obs), dtype=np.float32),  # (P, 3)
            state=np.asarray(b.state(obs), dtype=np.float32).ravel(),  # (D_s,)
            ee_pose=np.asarray(b.ee_pose(self.env, obs), dtype=np.float32).reshape(2, 4),
            raw=np.asarray(obs, dtype=np.float64).ravel(),  # what an expert reads
        )


class GymBenchmark(Benchmark):
    """A registered gymnasium id as a benchmark of one task (its id); see the module doc."""

    name = "gym"

    def __init__(
        self,
        env_id: str,
        point_cloud: str,
        state: str | None = None,
        success: str | None = None,
        ee_pose: str | None = None,
        expert: str | None = None,
        make_kwargs: dict[str, Any] | None = None,
        max_demo_steps: int = 200,
        post_success_steps: int = 5,
        max_attempts_factor: int = 3,
    ) -> None:
        if env_id not in gymnasium.registry:
            raise ValueError(f"gym benchmark: {env_id!r} is not a registered gymnasium id")
        self.env_id = env_id
        self.options = {
            "env_id": env_id,
            "point_cloud": point_cloud,
            "state": state,
            "success": success,
            "ee_pose": ee_pose,
            "expert": expert,
            "make_kwargs": dict(make_kwargs or {}),
            "max_demo_steps": max_demo_steps,
            "post_success_steps": post_success_steps,
        }
        self.point_cloud = load_function(point_cloud, "point_cloud")
        self.state = load_function(state, "state") if state else np.ravel
        self.success = load_function(success, "success") if success else _default_success
        self.ee_pose = load_function(ee_pose, "ee_pose") if ee_pose else _no_pose
        self.expert = expert
        self.max_attempts_factor = max_attempts_factor
        self._dims: tuple[int, int] | None = None

    def make_gym_env(self) -> gymnasium.Env:
        """The wrapped env, rendering ``rgb_array`` where the env offers it (for videos)."""
        kwargs = self.options["make_kwargs"]
        try:
            return gymnasium.make(self.env_id, render_mode="rgb_array", **kwargs)
        except Exception:  # an env without rgb_array rendering: no videos, same episodes
            return gymnasium.make(self.env_id, **kwargs)

    def tasks(self) -> list[str]:
        return [self.env_id]

    def categories(self) -> dict[str, str]:
        return {self.env_id: "gym"}

    def _probe(self) -> tuple[int, int]:
        if self._dims is None:
            env = GymEpisodeEnv(self)
            try:
                frame = env.reset(0)
                self._dims = (len(frame.state), int(np.prod(env.action_space.shape)))
            finally:
                env.close()
        return self._dims

    @property
    def state_dim(self) -> int:
        return self._probe()[0]

    @property
    def action_dim(self) -> int:
        return self._probe()[1]

    def make_env(self, task: str) -> GymEpisodeEnv:
        self.check_tasks([task])
        return GymEpisodeEnv(self)

    def make_evaluator(self, task: str) -> Evaluator:
        self.check_tasks([task])
        return Evaluator(task, lambda: GymEpisodeEnv(self))

    def _spec(self, tasks: Sequence[str], n_demos: int, seed: int) -> dict[str, Any]:
        return {
            "benchmark": self.name,
            "generator_version": GENERATOR_VERSION,
            "tasks": list(tasks),
            "n_demos": n_demos,
            "seed": seed,
            "options": self.options,
            "gymnasium": gymnasium.__version__,
        }

    def dataset_digest(self, tasks: str | Sequence[str], n_demos: int, seed: int) -> str:
        return digest_of(self._spec(self.check_tasks(tasks), n_demos, seed))

    def make_dataset(
        self,
        tasks: str | Sequence[str],
        n_demos: int,
        seed: int,
        cache_dir: str | Path,
        progress: bool = True,
    ) -> DatasetRef:
        names = self.check_tasks(tasks)
        if not self.expert:
            raise ValueError(f"gym benchmark {self.env_id}: demos need an `expert` option")
        expert = load_function(self.expert, "expert")
        spec = self._spec(names, n_demos, seed)
        digest = digest_of(spec)
        path = Path(cache_dir) / f"gym-{digest[:16]}.zarr"

        def build() -> tuple[list, list[str], dict[str, Any]]:
            episodes, stats = collect_demos(
                names,
                n_demos,
                seed,
                self.make_env,
                lambda task: expert,
                max_steps=self.options["max_demo_steps"],
                post_success_steps=self.options["post_success_steps"],
                max_attempts=self.max_attempts_factor * n_demos + 2,
                progress=progress,
            )
            return episodes, names, {"benchmark": self.name, "spec": spec, "expert_stats": stats}

        return DatasetRef(path=build_cached(path, digest, build), digest=digest)


def _no_pose(env: Any, obs: Any) -> np.ndarray:
    return np.zeros((2, 4), dtype=np.float32)


class EpisodeGymEnv(gymnasium.Env):
    """A gymnasium.Env over an EpisodeEnv: reward 1 on the step the task is solved, which ends
    the episode (terminated); ``max_steps`` truncates it, as the evaluation's step limit does."""

    metadata: ClassVar[dict[str, Any]] = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(
        self,
        episode_env: EpisodeEnv,
        *,
        seed: int = 0,
        action_dim: int,
        action_space: spaces.Box | None = None,
        max_steps: int = 300,
        render_mode: str | None = None,
    ) -> None:
        self._inner = episode_env
        self._next_seed = int(seed)
        self._steps = 0
        self.max_steps = max_steps
        self.render_mode = render_mode
        first = episode_env.reset(int(seed))  # the shapes, from the first episode's first frame
        n_points = first.point_cloud.shape[0] if first.point_cloud is not None else 0
        self.observation_space = spaces.Dict(
            {
                "point_cloud": spaces.Box(-np.inf, np.inf, (n_points, 3), np.float32),
                "state": spaces.Box(-np.inf, np.inf, first.state.shape, np.float32),
            }
        )
        self.action_space = action_space or spaces.Box(-np.inf, np.inf, (action_dim,), np.float32)

    @staticmethod
    def _obs(frame: Frame) -> dict[str, np.ndarray]:
        return {
            "point_cloud": np.asarray(frame.point_cloud, dtype=np.float32),
            "state": np.asarray(frame.state, dtype=np.float32),
        }

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        super().reset(seed=seed)
        episode = self._next_seed if seed is None else int(seed)
        self._next_seed = episode + 1
        self._steps = 0
        return self._obs(self._inner.reset(episode)), {"episode_seed": episode}

    def step(self, action: np.ndarray) -> tuple[dict[str, np.ndarray], float, bool, bool, dict]:
        frame, success = self._inner.step(np.asarray(action, dtype=np.float32))
        self._steps += 1
        truncated = not success and self._steps >= self.max_steps
        return self._obs(frame), float(success), bool(success), truncated, {"success": success}

    def render(self) -> np.ndarray | None:
        render = getattr(self._inner, "render_rgb", None)
        return render(128, 128) if self.render_mode == "rgb_array" and render else None

    def close(self) -> None:
        self._inner.close()


def as_gym(
    benchmark: Benchmark | str,
    task: str,
    seed: int = 0,
    *,
    max_steps: int = 300,
    render_mode: str | None = None,
    **options: Any,
) -> gymnasium.Env:
    """``benchmark`` (an instance, or a name built with ``options``) on ``task`` as a
    gymnasium.Env whose first unseeded reset is episode ``seed`` (see the module doc)."""
    bench = get_benchmark(benchmark, **options) if isinstance(benchmark, str) else benchmark
    make_env = getattr(bench, "make_env", None)
    if make_env is not None:
        env = make_env(task)
    else:
        evaluator = bench.make_evaluator(task)
        if evaluator is None:
            raise ValueError(f"benchmark {bench.name!r} has no simulator to step")
        env = evaluator.make_env()
    return EpisodeGymEnv(
        env,
        seed=seed,
        action_dim=bench.action_dim,
        action_space=getattr(env, "action_space", None),
        max_steps=max_steps,
        render_mode=render_mode,
    )
