"""CPU point clouds from a simulated depth camera: MuJoCo ray casting + crop + farthest point sampling.

Why ray casting: the embedded benchmark must run on machines without a GPU or an OpenGL context.
`mujoco.mj_multiRay` casts one ray per pixel of a pinhole camera against the current geometry, which
is exactly what a depth camera would measure, at a few milliseconds per 84x84 frame.

Excluded bodies (floor, table, the table's retaining wall, the mocap marker and, by default, the
Sawyer arm links above the wrist) are made invisible to the rays by moving their geoms to geom
group 5, which MetaWorld never uses and which the ray mask skips. For the table this is equivalent
to dropping its hits (everything behind it lies below the crop box) but skips its intersection
tests; for the arm it is a segmentation choice: the arm is not part of the task, its meshes are the
most expensive geometry to intersect (ray casting is 2-5x faster without them) and it can no longer
occlude the objects. The gripper (hand, claws, pads) and the wrist flange stay visible. The hits are
cropped to the workspace box and reduced to a fixed number of points by farthest point sampling
(`fpsample`, compiled; a numpy loop is 10-20x slower).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, model_validator

if TYPE_CHECKING:  # imported where a camera is built, so configs cost no MuJoCo import
    import mujoco

Vec3 = tuple[float, float, float]

# Rays see geom groups 0-2, what MuJoCo renders by default; MetaWorld keeps collision-only geoms in
# group 4. Excluded bodies are moved to group 5.
_VISIBLE_GROUPS = np.array([1, 1, 1, 0, 0, 0], dtype=np.uint8)
_HIDDEN_GROUP = 5

SAWYER_ARM_BODIES: tuple[str, ...] = (
    "base", "controller_box", "pedestal_feet", "torso", "pedestal", "right_arm_base_link",
    "right_l0", "head", "screen", "head_camera", "right_torso_itb", "right_l1", "right_l2",
    "right_l3", "right_l4", "right_arm_itb", "right_l5", "right_hand_camera", "right_wrist",
    "right_l6", "right_l4_2", "right_l2_2", "right_l1_2",
)  # fmt: skip
"""Sawyer links from the pedestal to the last joint; `right_hand` (flange) and the gripper stay."""


class PointCloudConfig(BaseModel):
    """Everything that decides what a point cloud looks like (and therefore the dataset digest)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    # 128x128 rays like DP3's MetaWorld depth renders (~1000 hits in the crop box per frame).
    width: int = Field(128, ge=8, le=2048, description="rays per image row")
    height: int = Field(128, ge=8, le=2048, description="rays per image column")
    fovy_deg: float = Field(58.0, gt=1.0, lt=170.0, description="vertical field of view")
    # A close look-at camera in front of the table, right of the robot and above it, chosen by
    # counting hits over all 50 tasks: it sees the gripper in every frame and the objects of all
    # tasks out to x = 0.45 (MetaWorld's corner cameras are ~1.5 m away: few points per object).
    position: Vec3 = (0.5, 0.2, 0.7)
    look_at: Vec3 = (0.08, 0.66, 0.13)
    up: Vec3 = (0.0, 0.0, 1.0)
    # Workspace box: the table top out to where pushed objects leave it, up to the lever's height.
    crop_min: Vec3 = (-0.6, 0.3, -0.02)
    crop_max: Vec3 = (0.7, 1.05, 0.5)
    n_points: int = Field(512, ge=1, le=100_000)
    max_distance: float = Field(3.0, gt=0.0, description="rays longer than this count as misses")
    exclude_bodies: tuple[str, ...] = Field(
        ("world", "tablelink", "RetainingWall", "mocap", *SAWYER_ARM_BODIES),
        description="bodies the camera does not see (rays pass through them); task walls stay",
    )
    fps_tree_height: int = Field(
        5, ge=1, le=16, description="fpsample KD-tree height (bucket 2**h)"
    )

    @model_validator(mode="after")
    def _check(self) -> PointCloudConfig:
        if any(lo >= hi for lo, hi in zip(self.crop_min, self.crop_max, strict=True)):
            raise ValueError(f"crop_min {self.crop_min} must be below crop_max {self.crop_max}")
        forward = np.subtract(self.look_at, self.position)
        if np.linalg.norm(forward) < 1e-6:
            raise ValueError("camera position and look_at must differ")
        if np.linalg.norm(np.cross(forward, self.up)) < 1e-6:
            raise ValueError("camera up vector must not be parallel to the viewing direction")
        return self


def ray_directions(cfg: PointCloudConfig) -> np.ndarray:
    """Unit ray directions in world frame, one per pixel, row-major -> (H*W, 3) float64.

    A static camera has fixed directions, so they are computed once per configuration.
    """
    forward = np.subtract(cfg.look_at, cfg.position).astype(np.float64)
    forward /= np.linalg.norm(forward)
    right = np.cross(forward, cfg.up)
    right /= np.linalg.norm(right)
    true_up = np.cross(right, forward)
    half_h = np.tan(np.deg2rad(cfg.fovy_deg) / 2.0)
    half_w = half_h * cfg.width / cfg.height
    # pixel centres on the image plane at unit distance
    u = ((np.arange(cfg.width) + 0.5) / cfg.width * 2.0 - 1.0) * half_w  # (W,)
    v = (1.0 - (np.arange(cfg.height) + 0.5) / cfg.height * 2.0) * half_h  # (H,)
    dirs = (
        forward[None, None, :]
        + u[None, :, None] * right[None, None, :]
        + v[:, None, None] * true_up[None, None, :]
    )  # (H, W, 3)
    dirs /= np.linalg.norm(dirs, axis=-1, keepdims=True)
    return np.ascontiguousarray(dirs.reshape(-1, 3))


def farthest_point_sample(points: np.ndarray, n_points: int, tree_height: int = 5) -> np.ndarray:
    """Reduce (M, 3) points to exactly (n_points, 3), deterministically.

    FPS starts from index 0 (not a random point) so the same frame always gives the same cloud.
    With fewer than n_points inputs the points are repeated cyclically: repeated points keep the
    cloud inside the crop box and leave a max-pooled PointNet feature unchanged (zero padding, as in
    DP3, would put fake points at the origin).
    """
    m = points.shape[0]
    if m == 0:
        raise ValueError("cannot sample from an empty point cloud")
    if m <= n_points:
        return points[np.arange(n_points) % m]
    h = max(1, min(tree_height, m.bit_length() - 1))  # fpsample needs 2**h <= number of points
    import fpsample

    idx = fpsample.bucket_fps_kdline_sampling(points, n_points, h=h, start_idx=0)
    return points[np.sort(idx)]


class RayCastCamera:
    """A static pinhole depth camera that turns the current MuJoCo state into an (n_points, 3) cloud."""

    def __init__(self, model: mujoco.MjModel, cfg: PointCloudConfig) -> None:
        self.model = model
        self.cfg = cfg
        self._origin = np.asarray(cfg.position, dtype=np.float64)  # (3,)
        self._dirs = ray_directions(cfg)  # (R, 3)
        n_rays = self._dirs.shape[0]
        self._geomid = np.zeros(n_rays, dtype=np.int32)  # (R,)
        self._dist = np.zeros(n_rays, dtype=np.float64)  # (R,)
        self._lo = np.asarray(cfg.crop_min)
        self._hi = np.asarray(cfg.crop_max)
        self._hide_excluded_bodies()

    def _hide_excluded_bodies(self) -> None:
        """Move geoms of excluded bodies to the hidden group (mutates this env's model on purpose).

        geom_group only affects visualisation and ray masks, never contacts: physics is unchanged.
        """
        import mujoco

        names = [
            mujoco.mj_id2name(self.model, mujoco.mjtObj.mjOBJ_BODY, i)
            for i in range(self.model.nbody)
        ]
        hidden_body = np.array([n in self.cfg.exclude_bodies for n in names], dtype=bool)
        hidden_body[0] = True  # body 0 is always the world, whatever its name
        self.model.geom_group[hidden_body[self.model.geom_bodyid]] = _HIDDEN_GROUP

    def raw_points(self, data: mujoco.MjData) -> np.ndarray:
        """All ray hits on kept bodies inside the crop box -> (M, 3) float64, M varies per frame."""
        import mujoco

        mujoco.mj_multiRay(
            self.model,
            data,
            self._origin,
            self._dirs.reshape(-1),
            _VISIBLE_GROUPS,
            1,  # include static geoms (fixed objects such as boxes and shelves)
            -1,  # no single body to exclude; excluded bodies sit in the hidden group
            self._geomid,
            self._dist,
            self._dirs.shape[0],
            self.cfg.max_distance,
        )
        hit = (self._geomid >= 0) & (self._dist <= self.cfg.max_distance)
        pts = self._origin + self._dist[hit, None] * self._dirs[hit]  # (M, 3)
        inside = np.all((pts >= self._lo) & (pts <= self._hi), axis=1)
        return pts[inside]

    def point_cloud(self, data: mujoco.MjData) -> np.ndarray:
        """The policy's observation cloud -> (n_points, 3) float32, always inside the crop box."""
        pts = self.raw_points(data)
        if pts.shape[0] == 0:
            # Nothing visible (should not happen with the gripper in view): a single point at the
            # box centre keeps shapes valid and deterministic.
            pts = ((self._lo + self._hi) / 2.0)[None, :]
        return farthest_point_sample(pts, self.cfg.n_points, self.cfg.fps_tree_height).astype(
            np.float32
        )
