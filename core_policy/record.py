"""Rollout media: evaluated episodes rendered to small videos, plus the policy's point clouds.

An :class:`EpisodeRecorder` is a RolloutObserver (core_policy.evaluate): for the first K
episodes of an evaluation it renders the episode's env every ``FRAME_EVERY`` steps at
``FRAME_SIZE`` pixels (MuJoCo's software EGL renderer, without shadows, reflections and
multisampling, takes ~25 ms a frame on one busy core here, ~0.15 s with them), stamps the step and the
episode's outcome in the corner, and writes ``<out>/<task>/<name>.mp4`` (H.264 through PyAV,
in-process; an animated ``.webp`` through Pillow where PyAV is missing) and
``<name>_cloud.png``: the point cloud the policy saw at a few steps.

It only reads the env (``render_rgb``) and the frames the policy was given, so recorded and
unrecorded evaluations are the same episodes with the same actions and outcomes. An env
without ``render_rgb``, or a machine without an offscreen renderer, is said once (a warning)
and recording skips; it never fails an evaluation.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from core_policy.evaluate import EpisodeEnv, EpisodeRecord, Frame

FRAME_SIZE = 128  # pixels, width and height (a multiple of 16: H.264 macro blocks)
FRAME_EVERY = 4  # environment steps between two video frames
FPS = 8  # video frames per second: a 150-step episode plays in ~5 s
CLOUD_VIEWS = 4  # point clouds in the PNG, spread over the episode
_warned: set[str] = set()  # reasons already said in this process


def _say_once(reason: str) -> None:
    if reason not in _warned:
        _warned.add(reason)
        warnings.warn(f"rollout recording skipped: {reason}", RuntimeWarning, stacklevel=3)


@dataclass
class _Tape:
    seed: int
    steps: int = 0
    frames: list[tuple[int, np.ndarray]] = field(default_factory=list)  # (step, (H, W, 3))
    clouds: list[tuple[int, np.ndarray]] = field(default_factory=list)  # (step, (P, 3))


class EpisodeRecorder:
    """Records episodes 0..episodes-1 of one rollout of ``task`` into ``out_dir/<task>/``.

    ``written`` lists the files made, relative to ``out_dir`` (what the caller publishes);
    ``prefix`` starts every file name (e.g. the evaluated epoch).
    """

    def __init__(self, task: str, episodes: int, out_dir: Path, prefix: str = "") -> None:
        self.task, self.episodes, self.out_dir, self.prefix = task, episodes, Path(out_dir), prefix
        self.written: list[str] = []
        self._tapes: dict[int, _Tape] = {}
        self._off = episodes < 1

    # ------------------------------------------------------------ RolloutObserver
    def on_reset(self, env: EpisodeEnv, index: int, seed: int, frame: Frame) -> None:
        if self._off or index >= self.episodes:
            return
        self._tapes[index] = _Tape(seed)
        self._capture(env, index, frame, force=True)

    def on_step(self, env: EpisodeEnv, index: int, frame: Frame, success: bool) -> None:
        tape = self._tapes.get(index)
        if tape is None or self._off:
            return
        tape.steps += 1
        self._capture(env, index, frame, force=success)

    def on_done(self, index: int, record: EpisodeRecord) -> None:
        tape = self._tapes.pop(index, None)
        if tape is None or self._off or not tape.frames:
            return
        try:
            self.written += self._write(tape, record)
        except Exception as e:  # an encoder problem must not fail the evaluation
            _say_once(f"writing {self.task} episode {record.seed} failed: {type(e).__name__}: {e}")

    # ------------------------------------------------------------ capture
    def _capture(self, env: EpisodeEnv, index: int, frame: Frame, force: bool) -> None:
        tape = self._tapes[index]
        if frame.point_cloud is not None:
            tape.clouds.append((tape.steps, np.array(frame.point_cloud, dtype=np.float32)))
        if not force and tape.steps % FRAME_EVERY:
            return
        render = getattr(env, "render_rgb", None)
        if render is None:
            self._off = True
            _say_once(f"{type(env).__name__} has no render_rgb(width, height)")
            return
        try:
            tape.frames.append((tape.steps, np.asarray(render(FRAME_SIZE, FRAME_SIZE))))
        except Exception as e:  # RenderUnavailable, or the GL backend's own error
            self._off = True
            _say_once(str(e))

    # ------------------------------------------------------------ output
    def _write(self, tape: _Tape, record: EpisodeRecord) -> list[str]:
        folder = self.out_dir / self.task
        folder.mkdir(parents=True, exist_ok=True)
        name = f"{self.prefix}seed{tape.seed}"
        if tape.frames[-1][0] != record.steps:  # the last step is always shown
            tape.frames.append((record.steps, tape.frames[-1][1]))
        label = f"success @{record.first_success_step}" if record.success else "failure"
        pictures = [stamp(img, f"step {step}", label, record.success) for step, img in tape.frames]
        video = encode_video(pictures, folder / name)
        out = [video.relative_to(self.out_dir).as_posix()]
        if tape.clouds:
            png = cloud_png(tape.clouds, folder / f"{name}_cloud.png", self.task)
            out.append(png.relative_to(self.out_dir).as_posix())
        return out


def stamp(image: np.ndarray, step: str, outcome: str, success: bool) -> np.ndarray:
    """The frame with the step (top left) and the outcome on green / red (bottom left)."""
    from PIL import Image, ImageDraw

    picture = Image.fromarray(np.ascontiguousarray(image[..., :3], dtype=np.uint8))
    draw = ImageDraw.Draw(picture)
    for text, y, fill in (
        (step, 2, (0, 0, 0)),
        (outcome, picture.height - 13, (0, 110, 0) if success else (160, 0, 0)),
    ):
        box = draw.textbbox((3, y), text)
        draw.rectangle((box[0] - 2, box[1] - 1, box[2] + 2, box[3] + 1), fill=fill)
        draw.text((3, y), text, fill=(255, 255, 255))
    return np.asarray(picture)


def encode_video(frames: list[np.ndarray], stem: Path) -> Path:
    """``stem``.mp4 (H.264, yuv420p: what browsers play, encoded in-process by PyAV's FFmpeg)
    or, without PyAV, ``stem``.webp (animated, by Pillow); returns the path written."""
    try:
        import av
    except ImportError:
        from PIL import Image

        path = stem.with_suffix(".webp")
        images = [Image.fromarray(f) for f in frames]
        images[0].save(
            path, save_all=True, append_images=images[1:], duration=int(1000 / FPS), loop=0
        )
        return path
    path = stem.with_suffix(".mp4")
    height, width = frames[0].shape[:2]
    with av.open(str(path), mode="w") as container:
        stream: Any = container.add_stream("libx264", rate=FPS)
        stream.width, stream.height, stream.pix_fmt = width, height, "yuv420p"
        for f in frames:
            container.mux(stream.encode(av.VideoFrame.from_ndarray(f, format="rgb24")))
        container.mux(stream.encode())  # flush the encoder
    return path


def cloud_png(clouds: list[tuple[int, np.ndarray]], path: Path, title: str) -> Path:
    """One row of 3-D scatter plots of the policy's point-cloud input at a few steps."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    picks = sorted(
        {round(i) for i in np.linspace(0, len(clouds) - 1, min(CLOUD_VIEWS, len(clouds)))}
    )
    fig = plt.figure(figsize=(2.6 * len(picks), 2.8), dpi=80)
    for k, i in enumerate(picks):
        step, pts = clouds[i]
        ax: Any = fig.add_subplot(1, len(picks), k + 1, projection="3d")
        ax.scatter(pts[:, 0], pts[:, 1], pts[:, 2], s=2, c=pts[:, 2], cmap="viridis")
        ax.set_title(f"step {step}", fontsize=9)
        ax.set_xticks([]), ax.set_yticks([]), ax.set_zticks([])
    fig.suptitle(f"{title}: point-cloud input ({len(clouds[0][1])} points)", fontsize=9)
    fig.savefig(path)
    plt.close(fig)
    return path
