"""Video fixtures the data tests write: synthetic rig motion encoded with three different writers."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np


def loco_frames(
    n_clips: int = 4, size: int = 160, fps: float = 30.0, seconds: float = 1.5, seed: int = 5
) -> tuple[np.ndarray, list[str]]:
    from wbvla_cli.data.synth_loco import LocoGenerator, LocoSynthConfig

    g = LocoGenerator(LocoSynthConfig(size=size, fps=fps, clip_seconds=seconds), seed=seed)
    clips = [g.clip(i) for i in range(n_clips)]
    g.close()
    return np.concatenate([c.frames for c in clips]), [c.attrs["primitive"] for c in clips]


def write_cv2(
    path: Path, frames: np.ndarray, fps: float, fourcc: str, size: tuple[int, int] | None = None
) -> Path:
    h, w = frames.shape[1:3]
    size = size or (w, h)
    vw = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*fourcc), fps, size)
    assert vw.isOpened(), f"OpenCV cannot write {fourcc}"
    for f in frames:
        vw.write(cv2.cvtColor(cv2.resize(f, size), cv2.COLOR_RGB2BGR))
    vw.release()
    return path


def write_h264(path: Path, frames: np.ndarray, fps: float) -> Path:
    """H.264 with the index at the front (+faststart), as cameras and phones write it."""
    from wbvla_cli.sim.video import write_mp4

    write_mp4(path, frames, fps)
    return path


def truncated_copy(src: Path, dst: Path, fraction: float = 0.5) -> Path:
    data = src.read_bytes()
    dst.write_bytes(data[: int(len(data) * fraction)])
    return dst
