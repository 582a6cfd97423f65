"""AgiBot World import: episodes of its on-disk layout into the clip store (``domain = mani``).

Layout read (AgiBot World Alpha/Beta)::

    ROOT/task_info/task_<task>.json                      a list of episodes: episode_id, task_name,
                                                         init_scene_text, label_info.action_config
                                                         [{start_frame, end_frame, action_text, skill}]
    ROOT/observations/<task>/<episode>/videos/head_color.mp4
    ROOT/proprio_stats/<task>/<episode>/proprio_stats.h5 (or aligned_joints.h5): state/joint/position (T, 14)

Each action_config segment becomes a clip whose instruction is its ``action_text`` (the episode's
``task_name`` when it has no segments); the 14 arm joint positions of every stored frame are kept.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

import h5py
import numpy as np

from wbvla_cli import fsutil
from wbvla_cli.contracts import ARM_DOF
from wbvla_cli.data import primitives as P
from wbvla_cli.data.ingest import IngestOptions, IngestResult
from wbvla_cli.data.store import ClipInfo, SourceRecord, StoreWriter
from wbvla_cli.data.video import VideoError, decode_thread, iter_queue, open_video, truncated
from wbvla_cli.errors import ConfigError

PROPRIO_FILES = ("proprio_stats.h5", "aligned_joints.h5")
JOINT_KEY = "state/joint/position"


@dataclass
class Episode:
    task: str
    episode: str
    task_name: str
    scene_text: str
    segments: list[tuple[int, int, str, str]]  # start_frame, end_frame (inclusive), action_text, skill
    video: Path
    proprio: Path | None


def _episodes_of(root: Path, info_file: Path) -> Iterator[Episode]:
    try:
        data = json.loads(info_file.read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError, UnicodeDecodeError) as e:
        raise ConfigError(f"AgiBot task file {info_file} cannot be read: {e}") from None
    if isinstance(data, dict):
        data = [data]
    if not isinstance(data, list):
        raise ConfigError(f"AgiBot task file {info_file} must hold a list of episodes")
    task = info_file.stem.removeprefix("task_")
    for ep in data:
        if not isinstance(ep, dict) or "episode_id" not in ep:
            raise ConfigError(f"AgiBot task file {info_file}: an entry has no episode_id")
        eid = str(ep["episode_id"])
        segs = []
        for a in (ep.get("label_info") or {}).get("action_config") or []:
            try:
                segs.append(
                    (
                        int(a["start_frame"]),
                        int(a["end_frame"]),
                        str(a.get("action_text", "")),
                        str(a.get("skill", "")),
                    )
                )
            except (KeyError, TypeError, ValueError):
                raise ConfigError(
                    f"AgiBot task file {info_file}: episode {eid} has an action_config entry without start_frame/end_frame"
                ) from None
        video = root / "observations" / task / eid / "videos" / "head_color.mp4"
        proprio = next(
            (
                root / "proprio_stats" / task / eid / f
                for f in PROPRIO_FILES
                if (root / "proprio_stats" / task / eid / f).is_file()
            ),
            None,
        )
        yield Episode(
            task, eid, str(ep.get("task_name", "")), str(ep.get("init_scene_text", "")), segs, video, proprio
        )


def find_episodes(root: str | Path) -> list[Episode]:
    root = Path(root)
    info = root / "task_info"
    if not info.is_dir():
        raise ConfigError(f"{root} is not an AgiBot World root (no task_info/ folder)")
    files = sorted(info.glob("task_*.json"))
    if not files:
        raise ConfigError(f"{info} has no task_<id>.json files")
    out: list[Episode] = []
    for f in files:
        out.extend(_episodes_of(root, f))
    return out


def _joints(path: Path) -> np.ndarray:
    try:
        with h5py.File(path, "r") as f:
            if JOINT_KEY not in f:
                raise VideoError(f"{path}: no {JOINT_KEY}")
            q = np.asarray(f[JOINT_KEY][:], dtype=np.float32)
    except OSError as e:
        raise VideoError(f"{path}: not a readable HDF5 file ({e})") from None
    if q.ndim != 2 or q.shape[1] != ARM_DOF:
        raise VideoError(f"{path}: {JOINT_KEY} has shape {q.shape}, expected (T, 14)")
    if not np.isfinite(q).all():
        raise VideoError(f"{path}: {JOINT_KEY} holds NaN or infinite values")
    return q


def import_episode(
    writer: StoreWriter, ep: Episode, opts: IngestOptions, progress: Callable[[int], None] | None = None
) -> IngestResult:
    name = f"{ep.task}/{ep.episode}"
    res = IngestResult(path=str(ep.video), status="failed")
    try:
        if not ep.video.is_file():
            raise VideoError(f"episode {name}: {ep.video} not found")
        if ep.proprio is None:
            raise VideoError(f"episode {name}: no {' or '.join(PROPRIO_FILES)}")
        sha = fsutil.sha256_file(ep.video)
        key = f"agibot:{sha}"
        if writer.has_source(key):
            res.status, res.reason = "skipped", "already in the store (same sha256)"
            return res
        joints = _joints(ep.proprio)
        cap, probe = open_video(ep.video)
        out_fps = probe.fps if opts.fps <= 0 else min(opts.fps, probe.fps)
        seg_name = f"agibot-{ep.task}-{ep.episode}"
        attrs = {
            "source_kind": "agibot",
            "source": str(ep.video),
            "source_sha256": sha,
            "task_id": ep.task,
            "episode_id": ep.episode,
            "task_name": ep.task_name,
            "init_scene_text": ep.scene_text,
            "proprio": str(ep.proprio),
            "fps": out_fps,
        }
        q, th, stats = decode_thread(cap, probe.fps, opts.fps if opts.fps < probe.fps else 0.0, opts.size)
        src_index: list[int] = []
        with writer.segment(seg_name, attrs) as seg:
            buf, ts, jb = [], [], []
            try:
                for i, t, frame in iter_queue(q):
                    if i >= len(joints):
                        continue  # frames without a joint row are dropped (and counted below)
                    buf.append(frame)
                    ts.append(t)
                    jb.append(joints[i])
                    src_index.append(i)
                    if len(buf) >= 32:
                        seg.append(
                            np.stack(buf),
                            np.asarray(ts),
                            arm_joints=np.stack(jb),
                            source_frame=np.asarray(src_index[-len(buf) :]),
                        )
                        buf, ts, jb = [], [], []
                    if progress is not None:
                        progress(1)
                if buf:
                    seg.append(
                        np.stack(buf),
                        np.asarray(ts),
                        arm_joints=np.stack(jb),
                        source_frame=np.asarray(src_index[-len(buf) :]),
                    )
            finally:
                stats["stop"].set()
                th.join(timeout=30)
                cap.release()
            decoded = int(stats["decoded"])
            if decoded == 0 or not src_index:
                seg.abort()
                raise VideoError(f"episode {name}: no frame could be decoded from {ep.video}")
            if truncated(decoded, probe.declared_frames, opts.truncation_tolerance):
                seg.abort()
                raise VideoError(
                    f"episode {name}: {ep.video} is truncated: decoded {decoded} of {probe.declared_frames} frames"
                )
            seg.set_attr("decoded_frames", decoded)
            seg.set_attr("joint_rows", len(joints))
            idx = np.asarray(src_index)
            tsa = seg.timestamps[:]
            segments = ep.segments or [(0, int(idx[-1]), ep.task_name, "")]
            clips = []
            for k, (f0, f1, text, _skill) in enumerate(segments):
                a = int(np.searchsorted(idx, f0, side="left"))
                b = int(np.searchsorted(idx, f1, side="right"))
                if b - a < opts.min_clip_frames:
                    continue
                clips.append(
                    ClipInfo(
                        clip_id=f"agibot-{ep.task}-{ep.episode}-{k:03d}",
                        segment=seg_name,
                        start=a,
                        length=b - a,
                        fps=out_fps,
                        primitive=P.MANIPULATE,
                        confidence=1.0,
                        t_start=float(tsa[a]),
                        t_end=float(tsa[b - 1]) + 1.0 / out_fps,
                        domain="mani",
                        instruction=text or ep.task_name,
                        source_kind="agibot",
                        source=str(ep.video),
                        source_sha256=sha,
                        has_arm_joints=True,
                    )
                )
            if not clips:
                seg.abort()
                raise VideoError(
                    f"episode {name}: no action segment of at least {opts.min_clip_frames} frames"
                )
            frames = len(src_index)
        writer.commit(SourceRecord(key, str(ep.video), seg_name, frames), clips)
        res.status, res.clips, res.frames, res.decoded = "ingested", len(clips), frames, decoded
    except VideoError as e:
        res.reason = str(e)
    return res
