"""Offscreen colour frames of a MuJoCo scene, for rollout videos (core_policy.record).

MuJoCo picks its OpenGL backend once, when ``mujoco`` is first imported, from ``MUJOCO_GL``
(glfw by default, which needs a display). :func:`prefer_headless_gl` makes that choice EGL
(Mesa's software EGL on a CPU machine: Debian's ``libegl1`` with ``libegl-mesa0``) when the
variable is unset, EGL is installed and MuJoCo is not imported yet; benchmarks call it before
they build a simulator. Rendering reads the simulator's state and never writes it, so a
rendered episode is the same episode.

Where no renderer can be built (no EGL, no display, MuJoCo already bound to glfw), the
frames are unavailable: :class:`RenderUnavailable` says why, and the recorder skips.
"""

from __future__ import annotations

import contextlib
import ctypes
import math
import os
import sys
from collections.abc import Sequence
from typing import Any

import numpy as np


class RenderUnavailable(RuntimeError):
    """No offscreen renderer here; the message says what is missing."""


def prefer_headless_gl() -> None:
    """Have MuJoCo render through EGL unless the user chose a backend or it is too late."""
    if "MUJOCO_GL" in os.environ or "mujoco" in sys.modules:
        return
    try:  # loading it is the check (ctypes.util.find_library would run ldconfig)
        ctypes.CDLL("libEGL.so.1")
    except OSError:
        return
    os.environ["MUJOCO_GL"] = "egl"


def look_at_camera(position: Sequence[float], look_at: Sequence[float]) -> dict[str, Any]:
    """MuJoCo free-camera settings (lookat, distance, azimuth, elevation) of a look-at camera."""
    forward = np.subtract(look_at, position).astype(float)
    distance = float(np.linalg.norm(forward))
    fx, fy, fz = forward / distance
    return {
        "lookat": np.asarray(look_at, dtype=float),
        "distance": distance,
        "azimuth": math.degrees(math.atan2(fy, fx)),
        "elevation": math.degrees(math.asin(fz)),
    }


class OffscreenView:
    """One offscreen renderer of a model, seen from a fixed free camera; built on first frame."""

    def __init__(self, model: Any, camera: dict[str, Any], width: int, height: int) -> None:
        self._model, self._camera = model, camera
        self._size = (width, height)
        self._renderer: Any = None
        self._cam: Any = None
        self._mujoco: Any = None

    def frame(self, data: Any) -> np.ndarray:
        """(H, W, 3) uint8 picture of ``data`` (read only); RenderUnavailable if none can be."""
        if self._renderer is None:
            self._open()
        self._renderer.update_scene(data, camera=self._cam)
        flags = self._renderer.scene.flags  # no shadows or reflections: ~6x faster in software
        flags[self._mujoco.mjtRndFlag.mjRND_SHADOW] = 0
        flags[self._mujoco.mjtRndFlag.mjRND_REFLECTION] = 0
        return np.asarray(self._renderer.render(), dtype=np.uint8).copy()

    def _open(self) -> None:
        try:
            import mujoco

            width, height = self._size
            quality = self._model.vis.quality
            samples, quality.offsamples = quality.offsamples, 0  # no multisampling: the context
            try:  # reads it once, here; the model gets its own value back at once
                self._renderer = mujoco.Renderer(self._model, height, width)
            finally:
                quality.offsamples = samples
        except Exception as e:  # the GL backend's own error: no display, no libEGL, ...
            backend = os.environ.get("MUJOCO_GL", "glfw (default)")
            raise RenderUnavailable(
                f"MuJoCo cannot render offscreen with MUJOCO_GL={backend}: "
                f"{type(e).__name__}: {e}. Install Debian's libegl1 and libegl-mesa0 and set "
                f"MUJOCO_GL=egl (or osmesa with libosmesa6) before MuJoCo is imported"
            ) from e
        self._mujoco = mujoco
        cam = mujoco.MjvCamera()
        cam.type = mujoco.mjtCamera.mjCAMERA_FREE
        cam.lookat[:] = self._camera["lookat"]
        cam.distance = self._camera["distance"]
        cam.azimuth = self._camera["azimuth"]
        cam.elevation = self._camera["elevation"]
        self._cam = cam

    def close(self) -> None:
        if self._renderer is not None:
            # a GL context torn down at interpreter exit leaves nothing to free
            with contextlib.suppress(Exception):
                self._renderer.close()
        self._renderer = None
