"""MetaWorld (v3, 50 tasks) as the embedded benchmark: CPU point clouds, expert demos, evaluation.

Observation fed to the policy, faithful to DP3's MetaWorld wrapper:
- point cloud: ray-cast depth camera (camera.py), (n_points, 3) xyz in the world frame;
- state (9,): hand body position, right finger site, left finger site (DP3's `get_robot_state`:
  end-effector pos + `rightEndEffector` + `leftEndEffector`). No goal: DP3 does not feed it.
The MTG future target per frame is ee_pose (2, 4): `tcp_center` xyz + gripper opening (obs[3]),
duplicated into both gripper slots for this single-arm robot.

Seeding: MetaWorld ignores reset(seed=...), and building a fresh
`gymnasium.make("Meta-World/MT1", env_name=task, seed=s)` per episode (the old definition) costs
~0.8 s: two MJCF compiles and the 50 goal-sampling resets of MT1. Instead one env per (task, batch
slot) is built once (MT1 with one goal: ~0.3 s), and episode seed s resets it the way MetaWorld
makes and sets its own tasks: the task's random vector (object and goal positions) is drawn
within `_random_reset_space` from a numpy Generator seeded by (s, crc32(task)), with MetaWorld's
own rejection of invalid layouts (an unfrozen reset_model), then frozen as `set_task` freezes a
task's vector, and the unwrapped env is reset from it (the wrapper's reset would set MT1's own
goal instead). The state after that reset depends only on (task, s): MuJoCo data is cleared and
every model field a task moves is set from the vector. Same seed -> identical first observation
in any process and after any history, in a few ms. Changing this definition changes demos and
evaluations: bump demos.GENERATOR_VERSION and ablate.plan.CODE_VERSION (2 and 2026.12-4
introduced it).
"""

from __future__ import annotations

import importlib.metadata
import warnings
import zlib
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from core_policy.envs.base import Benchmark, DatasetRef
from core_policy.envs.camera import PointCloudConfig, RayCastCamera
from core_policy.envs.demos import GENERATOR_VERSION, collect_demos
from core_policy.envs.metaworld_lengths import demo_lengths
from core_policy.envs.metaworld_tasks import ALL_V3_TASKS, DIFFICULTY
from core_policy.envs.render import OffscreenView, look_at_camera, prefer_headless_gl
from core_policy.envs.replay_zarr import build_cached, digest_of, open_arrays
from core_policy.evaluate import RAW_OBS_KEY, Evaluator, Frame

if TYPE_CHECKING:
    import gymnasium

# gymnasium, metaworld and mujoco are imported where an environment or expert is built, so that
# the benchmark's metadata (tasks, dimensions, dataset digests) costs no simulator import: that
# is what `ablate plan` and spec validation ask for.
prefer_headless_gl()  # MuJoCo, imported later, then renders offscreen through EGL (videos)

STATE_DIM = 9
ACTION_DIM = 4
MAX_EPISODE_STEPS = 500  # MetaWorld's max_path_length; stepping further raises inside MetaWorld
STATE_LAYOUT = "hand_pos(3) right_finger_pos(3) left_finger_pos(3)"
EE_POSE_LAYOUT = "2 slots x [tcp_center xyz, gripper opening obs[3]] (single arm: duplicated)"


def all_tasks() -> list[str]:
    """The 50 MetaWorld v3 task names in MetaWorld's own (stable) order."""
    return list(ALL_V3_TASKS)


class MetaWorldEnv:
    """EpisodeEnv for one task: one simulator, re-seeded per episode; frames with point clouds."""

    def __init__(
        self, task: str, point_cloud: PointCloudConfig, image_size: int | None = None
    ) -> None:
        if task not in ALL_V3_TASKS:
            raise ValueError(f"unknown MetaWorld task {task!r}; valid: {', '.join(all_tasks())}")
        self.task = task
        self.point_cloud = point_cloud
        self.image_size = image_size  # render (S, S, 3) frames beside the point cloud when set
        self._image_view: OffscreenView | None = None  # the task's shared one (_acquire_view)
        self._image_key: tuple[str, str, int] | None = None
        self._env: gymnasium.Env | None = None
        self._camera: RayCastCamera | None = None
        self._steps = 0
        self._started = False
        self._view: OffscreenView | None = None

    @property
    def sim(self) -> Any:
        """The live MetaWorld env (unwrapped) of the current episode, for inspection and benches."""
        if not self._started or self._env is None:
            raise RuntimeError("call reset(seed) first")
        return self._env.unwrapped

    def _build(self) -> gymnasium.Env:
        """The one gymnasium env of this slot (built on first use, ~0.3 s), task set once.

        MT1 with one goal (``num_goals=1``), not its default 50: ``reset`` replaces the task's
        random vector anyway, and sampling the 49 others costs ~0.5 s of resets per env built
        (every evaluator and demo builder builds one per task). Episodes are identical either
        way (tests/core_policy/test_envs_metaworld_reset.py compares them). MetaWorld keeps
        ``num_goals`` in a module global, restored here: other MT1 users in the process get 50.
        """
        if self._env is None:
            import gymnasium
            import metaworld  # (registers the Meta-World/* environments)

            goals = metaworld._N_GOALS
            try:
                env = gymnasium.make(
                    "Meta-World/MT1",
                    env_name=self.task,
                    seed=0,
                    disable_env_checker=True,
                    num_goals=1,
                )
            finally:
                metaworld._N_GOALS = goals
            env.reset()  # sets MT1's task: observability and task data; vector replaced below
            self._env = env
            self._camera = RayCastCamera(env.unwrapped.model, self.point_cloud)
        return self._env

    def reset(self, seed: int) -> Frame:
        sim = self._build().unwrapped
        rng = np.random.default_rng([int(seed), zlib.crc32(self.task.encode())])
        sim.np_random = rng  # MetaWorld draws the random vector from np_random when seeded
        sim.seeded_rand_vec = True
        sim._freeze_rand_vec = False
        sim.reset_model()  # draws (and where a task does, rejects) the vector; state reset below
        sim._freeze_rand_vec = True  # _last_rand_vec is that vector, frozen as set_task does
        obs, _ = sim.reset()  # the episode's initial state, from the frozen vector alone
        self._steps = 0
        self._started = True
        return self._frame(obs)

    def step(self, action: np.ndarray, observe: bool = True) -> tuple[Frame, bool]:
        if not self._started or self._env is None:
            raise RuntimeError("call reset(seed) before step()")
        if self._steps >= MAX_EPISODE_STEPS:
            raise ValueError(f"MetaWorld episodes last at most {MAX_EPISODE_STEPS} steps")
        # the unwrapped env: its wrappers (time limit, episode statistics) would count across
        # episodes, since episodes start with the unwrapped reset; they do not change the step
        obs, _reward, _terminated, _truncated, info = self._env.unwrapped.step(
            np.asarray(action, dtype=np.float32)
        )
        self._steps += 1
        return self._frame(obs, observe), bool(info["success"])

    @property
    def action_space(self) -> Any:
        """MetaWorld's own action space, Box(-1, 1, (4,)) (the gymnasium door reads it)."""
        return self._build().action_space

    def render_rgb(self, width: int, height: int) -> np.ndarray:
        """(height, width, 3) uint8 colour view of the current state from the point-cloud
        camera's pose (for rollout videos; reads the simulator, never steps it). Raises
        core_policy.envs.render.RenderUnavailable where no offscreen renderer can be built."""
        model = self.sim.model
        if self._view is None:
            camera = look_at_camera(self.point_cloud.position, self.point_cloud.look_at)
            self._view = OffscreenView(model, camera, width, height)
        return self._view.frame(self.sim.data)

    def close(self) -> None:
        if self._view is not None:
            self._view.close()
            self._view = None
        if self._image_key is not None:
            _release_view(self._image_key)
            self._image_key = self._image_view = None
        if self._env is not None:
            self._env.close()
        self._env = None
        self._camera = None
        self._started = False

    def _frame(self, obs: np.ndarray, observe: bool = True) -> Frame:
        assert self._env is not None and self._camera is not None
        sim = self._env.unwrapped
        data = sim.data  # mujoco.MjData
        state = np.concatenate(
            [
                data.body("hand").xpos,
                data.site("rightEndEffector").xpos,
                data.site("leftEndEffector").xpos,
            ]
        ).astype(np.float32)  # (9,)
        ee = np.array([*sim.tcp_center, obs[3]], dtype=np.float32)  # (4,)
        return Frame(
            point_cloud=self._camera.point_cloud(data) if observe else None,  # (P, 3)
            state=state,
            ee_pose=np.stack([ee, ee]),  # (2, 4)
            raw=np.array(obs, dtype=np.float64),  # (39,)
            image=self._image(data) if observe and self.image_size else None,  # (S, S, 3)
        )

    def _image(self, data: Any) -> np.ndarray:
        """The policy's colour view: the point-cloud camera's pose at image_size x image_size.
        Rendering reads the state only, so demos and evaluation see the same picture of the
        same state. One renderer serves every env of the task in this process (_acquire_view)."""
        if self._image_view is None:
            size = int(self.image_size or 0)
            self._image_key, self._image_view = _acquire_view(
                self.task, self.sim.model, self.point_cloud, size
            )
        return self._image_view.frame(data)


# (task, camera, size) -> [the renderer of the policy's colour frames, envs using it]: shared by
# every env of the task in the process, closed with the last one. An offscreen renderer holds
# its own GL context (~190 MB in Mesa's software EGL), and an evaluator keeps n_envs envs per
# task, so one renderer per env took 11.5 GB in a worker evaluating six tasks at 10 envs (Ray's
# memory monitor killed it). The envs of one task have identical models, and a renderer poses
# the scene from the data it is handed.
_IMAGE_VIEWS: dict[tuple[str, str, int], list[Any]] = {}


def _acquire_view(
    task: str, model: Any, camera_cfg: PointCloudConfig, size: int
) -> tuple[tuple[str, str, int], OffscreenView]:
    key = (task, camera_cfg.model_dump_json(), size)
    if key not in _IMAGE_VIEWS:
        camera = look_at_camera(camera_cfg.position, camera_cfg.look_at)
        _IMAGE_VIEWS[key] = [OffscreenView(model, camera, size, size), 0]
    _IMAGE_VIEWS[key][1] += 1
    return key, _IMAGE_VIEWS[key][0]


def _release_view(key: tuple[str, str, int]) -> None:
    entry = _IMAGE_VIEWS.get(key)
    if entry is None:
        return
    entry[1] -= 1
    if entry[1] <= 0:
        entry[0].close()
        del _IMAGE_VIEWS[key]


class ExpertPolicy:
    """MetaWorld's scripted expert as a PolicyFn, so it runs through the same evaluator.

    Experts read the simulator's 39-d observation, which the evaluator sends only to policies that
    declare `needs_raw_obs`; it acts every step (n_a = 1), as the experts are reactive.
    """

    needs_raw_obs = True
    n_obs = 1  # reactive: it only looks at the latest raw observation

    def __init__(self, task: str) -> None:
        from metaworld.policies import ENV_POLICY_MAP

        if task not in ENV_POLICY_MAP:
            raise ValueError(f"no scripted expert for {task!r}; valid: {', '.join(all_tasks())}")
        self._expert = ENV_POLICY_MAP[task]()

    def act(self, raw_obs: np.ndarray) -> np.ndarray:
        """(39,) simulator observation -> (4,) float32 action."""
        with warnings.catch_warnings():
            # experts warn on every large proportional gain; the env clips actions anyway
            warnings.filterwarnings("ignore", message=r"Constant\(s\) may be too high")
            return np.asarray(self._expert.get_action(raw_obs), dtype=np.float32)

    def __call__(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        raw = obs[RAW_OBS_KEY]  # (B, 39)
        return np.stack([self.act(r) for r in raw])[:, None, :]  # (B, 1, 4)


class MetaWorldBenchmark(Benchmark):
    """The embedded default benchmark (see module docstring for the observation layout)."""

    name = "metaworld"

    def __init__(
        self,
        point_cloud: PointCloudConfig | dict[str, Any] | None = None,
        n_points: int | None = None,
        max_demo_steps: int = MAX_EPISODE_STEPS,
        post_success_steps: int = 10,
        max_attempts_factor: int = 3,
        image_size: int | None = None,
    ) -> None:
        """point_cloud: camera/crop/sampling settings; n_points overrides point_cloud.n_points
        (the one setting that must match PolicyConfig.n_points); image_size: also render a
        square colour frame of that many pixels per side from the point-cloud camera (a 2-D
        image policy's observation, ``encoder.observation: image``), cached with the demos."""
        cfg = PointCloudConfig.model_validate(point_cloud or {})
        if n_points is not None:
            cfg = PointCloudConfig.model_validate({**cfg.model_dump(), "n_points": n_points})
        if not 1 <= max_demo_steps <= MAX_EPISODE_STEPS:
            raise ValueError(f"max_demo_steps must be in [1, {MAX_EPISODE_STEPS}]")
        if not 0 <= post_success_steps <= MAX_EPISODE_STEPS:
            raise ValueError(f"post_success_steps must be in [0, {MAX_EPISODE_STEPS}]")
        if not 1 <= max_attempts_factor <= 1000:
            raise ValueError("max_attempts_factor must be in [1, 1000]")
        if image_size is not None and not 16 <= image_size <= 512:
            raise ValueError("image_size must be in [16, 512] pixels (or left out: no images)")
        self.image_size = image_size
        self.point_cloud = cfg
        self.max_demo_steps = max_demo_steps
        self.post_success_steps = post_success_steps
        self.max_attempts_factor = max_attempts_factor

    def tasks(self) -> list[str]:
        return all_tasks()

    def categories(self) -> dict[str, str]:
        return {t: DIFFICULTY[t] for t in all_tasks()}

    @property
    def state_dim(self) -> int:
        return STATE_DIM

    @property
    def action_dim(self) -> int:
        return ACTION_DIM

    def make_env(self, task: str) -> MetaWorldEnv:
        self.check_tasks([task])
        return MetaWorldEnv(task, self.point_cloud, self.image_size)

    def make_evaluator(self, task: str) -> Evaluator:
        self.check_tasks([task])
        return Evaluator(task, lambda: MetaWorldEnv(task, self.point_cloud, self.image_size))

    def dataset_spec(self, tasks: Sequence[str], n_demos: int, seed: int) -> dict[str, Any]:
        """Everything that affects the generated data; its digest is the cache key."""
        return {
            "benchmark": self.name,
            "generator_version": GENERATOR_VERSION,
            "tasks": list(tasks),
            "n_demos": n_demos,
            "seed": seed,
            "point_cloud": self.point_cloud.model_dump(mode="json"),
            "max_demo_steps": self.max_demo_steps,
            "post_success_steps": self.post_success_steps,
            "metaworld": importlib.metadata.version("metaworld"),
            "mujoco": importlib.metadata.version("mujoco"),
            # Only where asked for: every dataset without images keeps its digest.
            **({"image_size": self.image_size} if self.image_size else {}),
        }

    def dataset_digest(self, tasks: str | Sequence[str], n_demos: int, seed: int) -> str:
        return digest_of(self.dataset_spec(self.check_tasks(tasks), n_demos, seed))

    def _cache_path(self, names: list[str], n_demos: int, seed: int, cache_dir: str | Path) -> Path:
        digest = digest_of(self.dataset_spec(names, n_demos, seed))
        return Path(cache_dir) / f"metaworld-{digest[:16]}.zarr"

    def episode_lengths(
        self, tasks: str | Sequence[str], n_demos: int, seed: int, cache_dir: str | Path
    ) -> tuple[list[int], str] | None:
        """From the demo cache when it was built, else from the versioned expert-length table
        (metaworld_lengths.py), which replays the generator's keep-and-cut rule."""
        names = self.check_tasks(tasks)
        path = self._cache_path(names, n_demos, seed, cache_dir)
        if (path / "meta").exists():
            ends = open_arrays(path, groups=("meta",))["meta/episode_ends"]
            return np.diff(ends, prepend=0).astype(int).tolist(), "demo cache"
        lengths: list[int] = []
        for task in names:
            found = demo_lengths(task, n_demos, seed, self.max_demo_steps, self.post_success_steps)
            if found is None:
                return None
            lengths += found
        return lengths, f"expert-length table (generator v{GENERATOR_VERSION})"

    def make_dataset(
        self,
        tasks: str | Sequence[str],
        n_demos: int,
        seed: int,
        cache_dir: str | Path,
        progress: bool = True,
    ) -> DatasetRef:
        names = self.check_tasks(tasks)
        spec = self.dataset_spec(names, n_demos, seed)
        digest = digest_of(spec)
        path = self._cache_path(names, n_demos, seed, cache_dir)

        def build() -> tuple[list, list[str], dict[str, Any]]:
            episodes, stats = collect_demos(
                names,
                n_demos,
                seed,
                lambda task: MetaWorldEnv(task, self.point_cloud, self.image_size),
                lambda task: ExpertPolicy(task).act,
                max_steps=self.max_demo_steps,
                post_success_steps=self.post_success_steps,
                max_attempts=self.max_attempts_factor * n_demos + 2,
                progress=progress,
            )
            attrs = {
                "benchmark": self.name,
                "spec": spec,
                "expert_stats": stats,
                "state_layout": STATE_LAYOUT,
                "ee_pose_layout": EE_POSE_LAYOUT,
            }
            return episodes, names, attrs

        return DatasetRef(path=build_cached(path, digest, build), digest=digest)
