"""Decoding a recorded rollout video back to frames: what the recording tests check."""

from __future__ import annotations

from pathlib import Path

import numpy as np


def decode_video(path: Path) -> list[np.ndarray]:
    """The (H, W, 3) uint8 frames of a video core_policy.record wrote (MP4 or animated WebP)."""
    if path.suffix == ".webp":
        from PIL import Image, ImageSequence

        with Image.open(path) as image:
            return [np.asarray(f.convert("RGB")) for f in ImageSequence.Iterator(image)]
    import av

    with av.open(str(path)) as container:
        return [f.to_ndarray(format="rgb24") for f in container.decode(video=0)]
