"""Ingesting real footage (video files, a live camera) into a clip store.

Frames stream from the decoding thread into one segment per source; the ego-motion labeller runs online
on the stored frames (a ring of grayscale frames, so hour-long videos need no more memory than short
ones). At the end the source becomes clips: by its label rows when the label file has any for it, else
by automatic segmentation, which assigns every stored frame to exactly one clip.
"""

from __future__ import annotations

import hashlib
import queue
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from wbvla_cli import fsutil
from wbvla_cli.data import egomotion as E
from wbvla_cli.data.labels import LabelRow
from wbvla_cli.data.store import ClipInfo, SourceRecord, StoreWriter
from wbvla_cli.data.video import VideoError, decode_thread, iter_queue, open_video, truncated

BATCH = 32


@dataclass(frozen=True)
class IngestOptions:
    fps: float = 0.0  # 0 keeps every decoded frame
    size: int = 128
    intrinsics: tuple[float, float, float, float] | None = None  # source pixels
    label: E.LabelConfig = field(default_factory=E.LabelConfig)
    min_clip_frames: int = 2
    truncation_tolerance: float = (
        0.05  # decoded frames may fall this short of the declared count (estimates vary)
    )


@dataclass
class IngestResult:
    path: str
    status: str  # ingested | skipped | failed
    clips: int = 0
    frames: int = 0
    decoded: int = 0
    reason: str = ""
    seconds: float = 0.0


class StreamWriter:
    """Writes one source's frames to a segment and labels them online.

    HDF5 compression runs in a writer thread: OpenCV's decoding, resizing and optical flow release the
    GIL, so on two cores the three overlap (benchmarks/ingest.py).
    """

    def __init__(self, seg, fps: float, K: np.ndarray | None, label_cfg: E.LabelConfig, want_labels: bool):
        self.seg = seg
        self.fps = fps
        self.buf: list[np.ndarray] = []
        self.ts: list[float] = []
        self.count = 0
        self.labeller = E.PairStream(fps, K, label_cfg) if want_labels else None
        self._q: queue.Queue = queue.Queue(maxsize=4)
        self._error: BaseException | None = None
        self._thread = threading.Thread(target=self._write_loop, name="wbvla-h5-writer", daemon=True)
        self._thread.start()

    def _write_loop(self) -> None:
        while True:
            item = self._q.get()
            if item is None:
                return
            if self._error is None:
                try:
                    self.seg.append(*item)
                except BaseException as e:  # re-raised in the caller's thread by close()
                    self._error = e

    def add(self, t: float, frame: np.ndarray) -> None:
        if self.labeller is not None:
            self.labeller.push(self.count, frame)
        self.buf.append(frame)
        self.ts.append(t)
        self.count += 1
        if len(self.buf) >= BATCH:
            self.flush()

    def flush(self) -> None:
        if self.buf:
            self._q.put((np.stack(self.buf), np.asarray(self.ts)))
            self.buf, self.ts = [], []

    def close(self) -> None:
        """Write what is buffered and wait for the writer; raises what the writer raised."""
        self.flush()
        self._q.put(None)
        self._thread.join()
        if self._error is not None:
            raise self._error


def _auto_clips(
    sw: StreamWriter, timestamps: np.ndarray, base: dict, cfg: E.LabelConfig, min_frames: int
) -> list[ClipInfo]:
    lab = sw.labeller
    assert lab is not None
    segs = E.segment(sw.count, lab.starts, lab.motions, sw.fps, cfg)
    clips = []
    for k, s in enumerate(segs):
        if s.end - s.start < min_frames:
            continue
        clips.append(
            ClipInfo(
                clip_id=f"{base['clip_prefix']}-{k:04d}",
                start=s.start,
                length=s.end - s.start,
                primitive=s.primitive,
                confidence=s.confidence,
                t_start=float(timestamps[s.start]),
                t_end=float(timestamps[s.end - 1]) + 1.0 / sw.fps,
                **base["clip"],
            )
        )
    return clips


def _label_clips(
    timestamps: np.ndarray, rows: list[LabelRow], base: dict, min_frames: int, fps: float
) -> list[ClipInfo]:
    clips = []
    for k, r in enumerate(rows):
        a = int(np.searchsorted(timestamps, r.start - 1e-6, side="left"))
        b = int(np.searchsorted(timestamps, r.end - 1e-6, side="left"))
        if b - a < min_frames:
            continue
        clips.append(
            ClipInfo(
                clip_id=f"{base['clip_prefix']}-{k:04d}",
                start=a,
                length=b - a,
                primitive=r.primitive,
                confidence=1.0,
                t_start=float(timestamps[a]),
                t_end=float(timestamps[b - 1]) + 1.0 / fps,
                **base["clip"],
            )
        )
    return clips


def ingest_video(
    writer: StoreWriter,
    path: Path,
    opts: IngestOptions,
    label_rows: list[LabelRow] | None = None,
    progress: Callable[[int], None] | None = None,
) -> IngestResult:
    """One video file into the store; a bad file is a ``failed`` result, never an exception."""
    t_begin = time.perf_counter()
    res = IngestResult(path=str(path), status="failed")
    try:
        if not path.is_file():
            raise VideoError(f"{path}: not found")
        if path.stat().st_size == 0:
            raise VideoError(f"{path}: zero-length file")
        sha = fsutil.sha256_file(path)
        key = f"file:{sha}"
        if writer.has_source(key):
            res.status, res.reason = "skipped", "already in the store (same sha256)"
            return res
        cap, probe = open_video(path)
        out_fps = probe.fps if opts.fps <= 0 else min(opts.fps, probe.fps)
        intervals = [(r.start, r.end) for r in label_rows] if label_rows else None
        seg_name = f"video-{sha[:16]}"
        attrs = {
            "source_kind": "file",
            "source": str(path),
            "source_sha256": sha,
            "source_fps": probe.fps,
            "source_fps_assumed": probe.fps_assumed,
            "source_size": [probe.width, probe.height],
            "fps": out_fps,
        }
        q, th, stats = decode_thread(cap, probe.fps, opts.fps if opts.fps < probe.fps else 0.0, opts.size)
        K = None
        with writer.segment(seg_name, attrs) as seg:
            sw: StreamWriter | None = None
            try:
                for _i, t, frame in iter_queue(q):
                    if sw is None:
                        geo = stats["geometry"]
                        if opts.intrinsics is not None:
                            intr = geo.intrinsics(*opts.intrinsics)
                            K = np.array([[intr[0], 0, intr[2]], [0, intr[1], intr[3]], [0, 0, 1.0]])
                            seg.set_attr("intrinsics", list(intr))
                        sw = StreamWriter(seg, out_fps, K, opts.label, want_labels=not label_rows)
                    if progress is not None:
                        progress(1)
                    if intervals is not None and not any(a - 1e-6 <= t < b for a, b in intervals):
                        continue
                    sw.add(t, frame)
            finally:
                stats["stop"].set()
                th.join(timeout=30)
                cap.release()
                if sw is not None:
                    sw.close()
            decoded = int(stats["decoded"])
            res.decoded = decoded
            if stats["error"] is not None:
                seg.abort()
                raise VideoError(f"{path}: decoding failed: {stats['error']}")
            if decoded == 0:
                seg.abort()
                raise VideoError(f"{path}: no frame could be decoded (unreadable or truncated)")
            declared = probe.declared_frames
            if truncated(decoded, declared, opts.truncation_tolerance):
                seg.abort()
                raise VideoError(f"{path}: truncated: decoded {decoded} of {declared} frames")
            if sw is None or sw.count == 0:
                seg.abort()
                raise VideoError(f"{path}: no frame falls inside its labelled intervals")
            timestamps = seg.timestamps[:]
            intr_t = None if K is None else (float(K[0, 0]), float(K[1, 1]), float(K[0, 2]), float(K[1, 2]))
            base = {
                "clip_prefix": f"{path.stem[:40]}-{sha[:8]}",
                "clip": {
                    "segment": seg_name,
                    "fps": out_fps,
                    "domain": "loco",
                    "source_kind": "file",
                    "source": str(path),
                    "source_sha256": sha,
                    "intrinsics": intr_t,
                },
            }
            if label_rows:
                clips = _label_clips(timestamps, label_rows, base, opts.min_clip_frames, out_fps)
            else:
                clips = _auto_clips(sw, timestamps, base, opts.label, 1)
            if not clips:
                seg.abort()
                raise VideoError(f"{path}: no clip of at least {opts.min_clip_frames} frames")
            seg.set_attr("decoded_frames", decoded)
            seg.set_attr("declared_frames", declared)
            frames = sw.count
        writer.commit(SourceRecord(key, str(path), seg_name, frames), clips)
        res.status, res.clips, res.frames = "ingested", len(clips), frames
    except VideoError as e:
        res.status, res.reason = "failed", str(e)
    res.seconds = time.perf_counter() - t_begin
    return res


def capture_camera(
    writer: StoreWriter,
    index: int,
    duration_s: float,
    opts: IngestOptions,
    progress: Callable[[int], None] | None = None,
    source=None,
) -> IngestResult:
    """Record ``duration_s`` seconds from camera ``index`` (``source`` overrides the OpenCV source)."""
    import cv2

    from wbvla_cli.data.video import Geometry, Resampler

    cap = source if source is not None else cv2.VideoCapture(index)
    res = IngestResult(path=f"camera:{index}", status="failed")
    if not cap.isOpened():
        res.reason = f"camera {index} cannot be opened (no such device, or it is in use)"
        return res
    stamp = time.strftime("%Y%m%dT%H%M%S")
    seg_name = f"camera{index}-{stamp}"
    cam_fps = float(cap.get(cv2.CAP_PROP_FPS) or 30.0)
    cam_fps = cam_fps if 0.5 < cam_fps < 1000 else 30.0
    out_fps = cam_fps if opts.fps <= 0 else min(opts.fps, cam_fps)
    sha = hashlib.sha256()
    attrs = {"source_kind": "camera", "source": f"camera:{index}", "fps": out_fps, "started": stamp}
    t0 = time.monotonic()
    res_s = Resampler(opts.fps if opts.fps < cam_fps else 0.0)
    with writer.segment(seg_name, attrs) as seg:
        sw = StreamWriter(seg, out_fps, None, opts.label, want_labels=True)
        geo = None
        while True:
            ok, bgr = cap.read()
            now = time.monotonic() - t0
            if not ok or bgr is None or now > duration_s:
                break
            if geo is None:
                geo = Geometry(bgr.shape[1], bgr.shape[0], opts.size)
            if not res_s.keep(now):
                continue
            frame = geo.apply(bgr)
            sha.update(frame.tobytes())
            sw.add(now, frame)
            if progress is not None:
                progress(1)
        cap.release()
        sw.close()
        if sw.count < 2:
            seg.abort()
            res.reason = f"camera {index} gave {sw.count} frames"
            return res
        # the camera's delivered rate, not its nominal one
        timestamps = seg.timestamps[:]
        measured = (sw.count - 1) / max(timestamps[-1] - timestamps[0], 1e-6)
        seg.set_attr("measured_fps", measured)
        digest = sha.hexdigest()
        seg.set_attr("source_sha256", digest)
        base = {
            "clip_prefix": seg_name,
            "clip": {
                "segment": seg_name,
                "fps": out_fps,
                "domain": "loco",
                "source_kind": "camera",
                "source": f"camera:{index}",
                "source_sha256": digest,
            },
        }
        clips = _auto_clips(sw, timestamps, base, opts.label, 1)
        frames = sw.count
    writer.commit(SourceRecord(f"camera:{digest}", f"camera:{index}", seg_name, frames), clips)
    res.status, res.clips, res.frames = "ingested", len(clips), frames
    return res
