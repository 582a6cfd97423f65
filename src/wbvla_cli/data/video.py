"""Reading video files and cameras with OpenCV: resampling, resize-and-crop, and a decoding thread.

OpenCV's calls release the GIL, so decoding (and the resize) run in a thread beside the main thread's
labelling and HDF5 writes; on two cores ingestion keeps close to decode-only speed (benchmarks/ingest.py).
"""

from __future__ import annotations

import math
import os
import queue
import threading
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from wbvla_cli.errors import WbvlaError

VIDEO_SUFFIXES = (".mp4", ".mov", ".avi", ".mkv", ".m4v", ".webm")


class VideoError(WbvlaError):
    """A video that cannot be read (reported by name; other inputs go on)."""


@dataclass(frozen=True)
class Geometry:
    """Resize so that the short side is ``size``, then centre-crop to size x size (size 0: keep)."""

    src_w: int
    src_h: int
    size: int

    @property
    def scale(self) -> float:
        return 1.0 if self.size <= 0 else self.size / min(self.src_w, self.src_h)

    @property
    def resized(self) -> tuple[int, int]:
        s = self.scale
        return max(1, int(round(self.src_w * s))), max(1, int(round(self.src_h * s)))

    @property
    def out(self) -> tuple[int, int]:
        if self.size <= 0:
            return self.src_w, self.src_h
        return self.size, self.size

    @property
    def offset(self) -> tuple[int, int]:
        rw, rh = self.resized
        ow, oh = self.out
        return (rw - ow) // 2, (rh - oh) // 2

    def apply(self, bgr: np.ndarray) -> np.ndarray:
        """BGR source frame -> RGB output frame."""
        if self.size > 0:
            rw, rh = self.resized
            # halve by area averaging (OpenCV's fast integer path) while at least 2x too large,
            # then one bilinear step of less than 2x: 7x faster than one fractional INTER_AREA resize
            while bgr.shape[1] >= 2 * rw and bgr.shape[0] >= 2 * rh:
                bgr = cv2.resize(bgr, (bgr.shape[1] // 2, bgr.shape[0] // 2), interpolation=cv2.INTER_AREA)
            if (rw, rh) != (bgr.shape[1], bgr.shape[0]):
                bgr = cv2.resize(bgr, (rw, rh), interpolation=cv2.INTER_LINEAR)
            ox, oy = self.offset
            bgr = bgr[oy : oy + self.size, ox : ox + self.size]
        return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)

    def intrinsics(self, fx: float, fy: float, cx: float, cy: float) -> tuple[float, float, float, float]:
        """Source-pixel intrinsics mapped to the output frame."""
        s = self.scale
        ox, oy = self.offset
        return fx * s, fy * s, cx * s - ox, cy * s - oy


class Resampler:
    """Keeps the frames nearest a target rate: frame i (time t_i) is kept when t_i reaches the next tick.

    ``fps <= 0`` keeps every frame; a target at or above the source rate keeps every frame too.
    """

    def __init__(self, fps: float):
        self.period = 1.0 / fps if fps > 0 else 0.0
        self.next_t = 0.0

    def keep(self, t: float) -> bool:
        if self.period == 0.0:
            return True
        if t + 1e-6 >= self.next_t:
            self.next_t = max(self.next_t + self.period, t + 0.5 * self.period)
            return True
        return False


@dataclass
class VideoProbe:
    path: Path
    fps: float
    declared_frames: int
    width: int
    height: int
    fps_assumed: bool = False


def open_video(path: str | os.PathLike[str]) -> tuple[cv2.VideoCapture, VideoProbe]:
    p = Path(path)
    if not p.is_file():
        raise VideoError(f"{p}: not found")
    if p.stat().st_size == 0:
        raise VideoError(f"{p}: zero-length file")
    cap = cv2.VideoCapture(str(p), cv2.CAP_FFMPEG)
    if not cap.isOpened():
        raise VideoError(f"{p}: cannot be opened as a video (unknown format, unreadable or truncated)")
    fps = float(cap.get(cv2.CAP_PROP_FPS) or 0.0)
    assumed = not (0.5 < fps < 1000.0) or math.isnan(fps)
    if assumed:
        fps = 30.0
    n = int(cap.get(cv2.CAP_PROP_FRAME_COUNT) or 0)
    w = int(cap.get(cv2.CAP_PROP_FRAME_WIDTH) or 0)
    h = int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT) or 0)
    return cap, VideoProbe(p, fps, max(n, 0), w, h, assumed)


def truncated(decoded: int, declared: int, tolerance: float) -> bool:
    """Whether a file decoded more than ``tolerance`` (and 2 frames) short of the frame count it declares.

    Some containers only estimate their count, hence the tolerance; a declared count of 0 means unknown.
    """
    return declared > 0 and decoded < declared * (1.0 - tolerance) - 2


_END = object()


def decode_thread(
    cap: cv2.VideoCapture, fps_src: float, resample_fps: float, geometry_size: int, maxsize: int = 64
) -> tuple[queue.Queue, threading.Thread, dict]:
    """Decode in a thread. The queue yields (source index, t, RGB frame) tuples, then a final _END.

    ``stats`` receives ``decoded`` (every frame OpenCV returned) and ``geometry`` once known.
    """
    q: queue.Queue = queue.Queue(maxsize=maxsize)
    stats: dict = {"decoded": 0, "geometry": None, "error": None}
    stop = threading.Event()

    def run() -> None:
        res = Resampler(resample_fps)
        geo = None
        i = 0
        try:
            while not stop.is_set():
                ok, bgr = cap.read()
                if not ok or bgr is None:
                    break
                t = i / fps_src
                if geo is None:
                    geo = Geometry(bgr.shape[1], bgr.shape[0], geometry_size)
                    stats["geometry"] = geo
                if res.keep(t):
                    q.put((i, t, geo.apply(bgr)))
                i += 1
                stats["decoded"] = i
        except Exception as e:  # pragma: no cover - OpenCV errors surface as a failed input
            stats["error"] = e
        finally:
            q.put(_END)

    th = threading.Thread(target=run, name="wbvla-decode", daemon=True)
    th.start()
    stats["stop"] = stop
    return q, th, stats


def iter_queue(q: queue.Queue) -> Iterator[tuple[int, float, np.ndarray]]:
    while True:
        item = q.get()
        if item is _END:
            return
        yield item


def decode_only(path: str | os.PathLike[str]) -> int:
    """Frames OpenCV decodes from ``path`` (the benchmark's reference and the tests' ground truth)."""
    cap, _ = open_video(path)
    n = 0
    while True:
        ok, _f = cap.read()
        if not ok:
            break
        n += 1
    cap.release()
    return n


def find_videos(paths: list[str | os.PathLike[str]]) -> list[Path]:
    """Files as given; directories expanded (recursively) to their video files, sorted."""
    out: list[Path] = []
    for p in map(Path, paths):
        if p.is_dir():
            out.extend(sorted(q for q in p.rglob("*") if q.is_file() and q.suffix.lower() in VIDEO_SUFFIXES))
        else:
            out.append(p)
    return out
