"""Episode videos of the agentview camera (GIF via imageio; MP4 when the path ends in .mp4 and an
ffmpeg plugin is installed)."""
from __future__ import annotations

from pathlib import Path

import imageio.v3 as iio
import numpy as np

from robossm_ros.data.contract import load_contract


def write_video(path: str | Path, frames: list[np.ndarray], fps: float | None = None) -> Path:
    """Write (H, W, 3) uint8 frames to ``path`` (.gif or .mp4); returns the path.

    ``fps`` defaults to the control rate (one frame per control step plays in real time).

    Raises:
        ValueError: no frames, or frames of different shapes.
    """
    if not frames:
        raise ValueError(f"{path}: no frames to write")
    shape = frames[0].shape
    if any(f.shape != shape for f in frames):
        raise ValueError(f"{path}: frames have different shapes (first is {shape})")
    fps = fps or load_contract().control_rate_hz
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    stack = np.stack(frames).astype(np.uint8)
    if path.suffix == ".gif":
        iio.imwrite(path, stack, duration=1000.0 / fps, loop=0)
    else:
        iio.imwrite(path, stack, fps=fps)
    return path
