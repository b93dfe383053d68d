"""PointReach: a point robot on a plane drives to a goal; a complete ablate benchmark plugin.

Small but real: a seeded simulator, a scripted expert, demos and closed-loop evaluation through
core_policy's own collect_demos / build_cached / Evaluator, so a study trains and evaluates on
it exactly as on MetaWorld. Observation per frame:
- point cloud (n_points, 3): half the points around the agent, half around the goal (z ~ 0);
- state (3,): agent xyz (the goal is only in the cloud, as DP3 feeds no goal);
- ee_pose (2, 4): agent xyz + gripper 0, duplicated into both slots (single "arm");
- action (2,): velocity in [-1, 1]^2, scaled by MAX_SPEED per step.
"""

from __future__ import annotations

import zlib
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from core_policy.envs.base import Benchmark, DatasetRef
from core_policy.envs.demos import GENERATOR_VERSION, collect_demos
from core_policy.envs.replay_zarr import build_cached, digest_of
from core_policy.evaluate import Evaluator, Frame

VERSION = 1  # bump when reset/step/expert change the generated data
MAX_SPEED = 0.1  # arena units per step at |action| = 1
SUCCESS_RADIUS = 0.08
GOAL_DISTANCE = {"reach-near": 0.3, "reach-far": 0.7}  # task -> start-to-goal distance
CATEGORY = {"reach-near": "easy", "reach-far": "hard"}


class PointReachEnv:
    """EpisodeEnv: reset(seed) -> Frame, step(action) -> (Frame, solved), close()."""

    def __init__(self, task: str, n_points: int) -> None:
        self.task, self.n_points = task, n_points
        self._rng = np.random.default_rng(0)
        self.agent = np.zeros(2)
        self.goal = np.zeros(2)

    def reset(self, seed: int) -> Frame:
        # same (task, seed) -> same start, goal and point samples, in any process
        self._rng = np.random.default_rng([int(seed), zlib.crc32(self.task.encode())])
        self.agent = self._rng.uniform(-0.5, 0.5, 2)
        angle = self._rng.uniform(0, 2 * np.pi)
        offset = GOAL_DISTANCE[self.task] * np.array([np.cos(angle), np.sin(angle)])
        self.goal = np.clip(self.agent + offset, -1.0, 1.0)
        return self._frame()

    def step(self, action: np.ndarray, observe: bool = True) -> tuple[Frame, bool]:
        velocity = np.clip(np.asarray(action, dtype=np.float64), -1.0, 1.0) * MAX_SPEED
        self.agent = np.clip(self.agent + velocity, -1.0, 1.0)
        solved = bool(np.linalg.norm(self.goal - self.agent) < SUCCESS_RADIUS)
        return self._frame(observe), solved

    def close(self) -> None:
        pass

    def _frame(self, observe: bool = True) -> Frame:
        pos = np.array([*self.agent, 0.0], dtype=np.float32)
        cloud = None
        if observe:
            half = self.n_points // 2
            centers = np.repeat([pos, [*self.goal, 0.0]], [half, self.n_points - half], axis=0)
            cloud = (centers + self._rng.normal(0, 0.02, centers.shape)).astype(np.float32)
        ee = np.array([*pos, 0.0], dtype=np.float32)
        return Frame(
            point_cloud=cloud,  # (P, 3)
            state=pos,  # (3,)
            ee_pose=np.stack([ee, ee]),  # (2, 4)
            raw=np.concatenate([self.agent, self.goal]),  # (4,) what the expert reads
        )


def expert(raw: np.ndarray) -> np.ndarray:
    """Scripted expert: full speed toward the goal, slowing down on the last step."""
    agent, goal = raw[:2], raw[2:]
    return np.clip((goal - agent) / MAX_SPEED, -1.0, 1.0).astype(np.float32)


class PointReachBenchmark(Benchmark):
    name = "point_reach"

    def __init__(self, n_points: int = 64, max_demo_steps: int = 40) -> None:
        """Options (spec `benchmark.options`): n_points must match the policy's; demos stop at
        max_demo_steps."""
        if n_points < 2:
            raise ValueError("n_points must be >= 2 (points around the agent and the goal)")
        self.n_points, self.max_demo_steps = n_points, max_demo_steps

    def tasks(self) -> list[str]:
        return list(GOAL_DISTANCE)

    def categories(self) -> dict[str, str]:
        return dict(CATEGORY)

    @property
    def state_dim(self) -> int:
        return 3

    @property
    def action_dim(self) -> int:
        return 2

    def _spec(self, tasks: list[str], n_demos: int, seed: int) -> dict[str, Any]:
        """Everything that changes the generated data; its digest names the cached dataset."""
        return {
            "benchmark": self.name,
            "version": VERSION,
            "generator_version": GENERATOR_VERSION,
            "tasks": tasks,
            "n_demos": n_demos,
            "seed": seed,
            "n_points": self.n_points,
            "max_demo_steps": self.max_demo_steps,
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
        spec = self._spec(names, n_demos, seed)
        digest = digest_of(spec)

        def build() -> tuple[list, list[str], dict[str, Any]]:
            episodes, stats = collect_demos(
                names,
                n_demos,
                seed,
                lambda task: PointReachEnv(task, self.n_points),
                lambda task: expert,
                max_steps=self.max_demo_steps,
                post_success_steps=2,
                max_attempts=2 * n_demos + 2,
                progress=progress,
            )
            return episodes, names, {"benchmark": self.name, "spec": spec, "expert_stats": stats}

        path = Path(cache_dir) / f"point_reach-{digest[:16]}.zarr"
        return DatasetRef(path=build_cached(path, digest, build), digest=digest)

    def make_evaluator(self, task: str) -> Evaluator:
        self.check_tasks([task])
        return Evaluator(task, lambda: PointReachEnv(task, self.n_points))
