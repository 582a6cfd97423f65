"""The clip store: HDF5 files of uint8 frames plus an index of clips (see docs/data.md for the schema).

A store is a directory::

    index.h5               the clip table and the ingested-source table (schema ``wbvla-clip-store`` v1)
    segments/<id>.h5       one file per source video, camera capture, synthetic clip or AgiBot episode:
                           frames (T, H, W, 3) uint8, timestamps (T,), optional per-frame arrays

A clip is a contiguous frame range of one segment with its metadata (primitive, confidence, fps, source,
instruction, ...). Writes are crash-safe by construction: a segment is written under a temporary name and
renamed when complete, then ``index.h5`` is rewritten under a temporary name and renamed. A killed
process therefore leaves the previous index, which names only complete segments; leftover temporary
files are removed when the store is next opened for writing.

Random ``(o_t, o_{t+k})`` pairs are O(1): :class:`PairSampler` draws a flat frame slot and reads the two
frames from the segment's (1, H, W, 3) chunks.
"""

from __future__ import annotations

import contextlib
import datetime as _dt
import hashlib
import json
import os
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from wbvla_cli import __version__, fsutil
from wbvla_cli.data.primitives import PRIMITIVES
from wbvla_cli.errors import WbvlaError

SCHEMA = "wbvla-clip-store"
SCHEMA_VERSION = 1
INDEX = "index.h5"
SEGMENTS = "segments"
# gzip is readable by every HDF5 tool; level 1 with the shuffle filter keeps writes fast (docs/data.md)
COMPRESSION = {"compression": "gzip", "compression_opts": 1, "shuffle": True}

_STR_COLUMNS = (
    "clip_id",
    "segment",
    "primitive",
    "domain",
    "split",
    "instruction",
    "source_kind",
    "source",
    "source_sha256",
)
_INT_COLUMNS = ("start", "length", "seed")
_FLOAT_COLUMNS = ("fps", "confidence", "t_start", "t_end")
_BOOL_COLUMNS = ("has_arm_joints", "has_camera_pose")


class StoreError(WbvlaError):
    """A clip store that cannot be opened, written or used as asked."""


@dataclass
class ClipInfo:
    """One clip: frames ``[start, start + length)`` of ``segment``."""

    clip_id: str
    segment: str
    start: int
    length: int
    fps: float
    primitive: str
    confidence: float = 1.0
    t_start: float = 0.0
    t_end: float = 0.0
    domain: str = "loco"  # loco | mani
    split: str = "train"  # train | val
    instruction: str = ""
    source_kind: str = "file"  # file | camera | synthetic | agibot
    source: str = ""  # file path, camera index, generator name, AgiBot episode path
    source_sha256: str = ""
    seed: int = -1
    has_arm_joints: bool = False
    has_camera_pose: bool = False
    intrinsics: tuple[float, float, float, float] | None = None  # fx, fy, cx, cy at the store's resolution

    @property
    def seconds(self) -> float:
        return self.length / self.fps if self.fps > 0 else 0.0


@dataclass
class SourceRecord:
    """An ingested input: the key skips it on a re-run (a file's sha256, a generator's seed and config)."""

    key: str
    path: str
    segment: str
    frames: int


@dataclass
class SegmentData:
    """What a generator or an importer hands to :meth:`StoreWriter.add_segment` in one piece."""

    frames: np.ndarray  # (T, H, W, 3) uint8
    timestamps: np.ndarray  # (T,) seconds
    attrs: dict[str, Any] = field(default_factory=dict)
    per_frame: dict[str, np.ndarray] = field(
        default_factory=dict
    )  # camera_pose (T, 7), arm_joints (T, 14), ...


def _clip_hash(clip_id: str) -> float:
    return int(hashlib.sha1(clip_id.encode("utf-8")).hexdigest()[:8], 16) / 2**32


def split_for(clip_id: str, val_fraction: float) -> str:
    """Deterministic train/val assignment by clip: stable when the store grows."""
    return "val" if _clip_hash(clip_id) < val_fraction else "train"


def resolve_store_path(path: str | os.PathLike[str]) -> Path:
    """A store directory, its index.h5, or a collect-ego run directory holding ``store/``."""
    p = Path(path)
    if p.is_file() and p.name == INDEX:
        return p.parent
    if (p / INDEX).is_file():
        return p
    if (p / "store" / INDEX).is_file():
        return p / "store"
    if not p.exists():
        raise StoreError(f"clip store not found: {p}")
    raise StoreError(f"not a clip store (no {INDEX}): {p}")


def store_input(path: str | os.PathLike[str]) -> dict[str, Any]:
    """The manifest entry of a store read as a parent. A store inside a run directory (a collect-ego run's
    ``store/``) must belong to a complete collect-ego run; a bare store is named by its index's sha256."""
    from wbvla_cli import fsutil
    from wbvla_cli.runs import MANIFEST, open_parent

    p = resolve_store_path(path)
    if (p.parent / MANIFEST).is_file():
        return {**open_parent(p.parent, "collect-ego").as_input(), "store": str(p)}
    return {"store": str(p), "index_sha256": fsutil.sha256_file(p / INDEX)}


# ----------------------------------------------------------------------------- reading
class ClipStore:
    """A clip store opened for reading. Segment files are opened lazily and kept open."""

    def __init__(self, path: str | os.PathLike[str]):
        self.path = resolve_store_path(path)
        self.attrs, self.clips, self.sources = _read_index(self.path / INDEX)
        self.height = int(self.attrs["height"])
        self.width = int(self.attrs["width"])
        self._handles: dict[str, h5py.File] = {}

    # metadata
    def __len__(self) -> int:
        return len(self.clips)

    @property
    def frames_total(self) -> int:
        return int(sum(c.length for c in self.clips))

    def select(
        self, split: str | None = None, domain: str | None = None, primitives: Sequence[str] | None = None
    ) -> list[int]:
        """Indices of clips matching the filters."""
        out = []
        for i, c in enumerate(self.clips):
            if split is not None and c.split != split:
                continue
            if domain is not None and c.domain != domain:
                continue
            if primitives is not None and c.primitive not in primitives:
                continue
            out.append(i)
        return out

    def summary(self) -> dict[str, Any]:
        prims: dict[str, int] = {}
        for c in self.clips:
            prims[c.primitive] = prims.get(c.primitive, 0) + 1
        ordered = {p: prims[p] for p in PRIMITIVES if p in prims}
        ordered.update({p: n for p, n in prims.items() if p not in ordered})
        seconds = sum(c.seconds for c in self.clips)
        return {
            "clips": len(self.clips),
            "frames": self.frames_total,
            "hours": seconds / 3600.0,
            "primitives": ordered,
            "sources": len({(c.source_kind, c.source_sha256 or f"{c.source}#{c.seed}") for c in self.clips}),
        }

    # frames
    def _segment(self, name: str) -> h5py.File:
        f = self._handles.get(name)
        if f is None:
            p = self.path / SEGMENTS / f"{name}.h5"
            try:
                f = h5py.File(p, "r")
            except (OSError, FileNotFoundError) as e:
                raise StoreError(f"segment {p} of store {self.path} cannot be read: {e}") from None
            self._handles[name] = f
        return f

    def frames(self, clip: int | ClipInfo, t0: int = 0, t1: int | None = None) -> np.ndarray:
        c = self.clips[clip] if isinstance(clip, int) else clip
        t1 = c.length if t1 is None else t1
        if not (0 <= t0 <= t1 <= c.length):
            raise IndexError(f"frames [{t0}, {t1}) outside clip {c.clip_id} of {c.length} frames")
        return self._segment(c.segment)["frames"][c.start + t0 : c.start + t1]

    def frame(self, clip: int, t: int) -> np.ndarray:
        c = self.clips[clip]
        if not 0 <= t < c.length:
            raise IndexError(f"frame {t} outside clip {c.clip_id} of {c.length} frames")
        return self._segment(c.segment)["frames"][c.start + t]

    def read_pair(self, clip: int, t: int, k: int) -> tuple[np.ndarray, np.ndarray]:
        """Frames t and t + k of a clip (two single-frame chunk reads)."""
        c = self.clips[clip]
        ds = self._segment(c.segment)["frames"]
        return ds[c.start + t], ds[c.start + t + k]

    def segment_attrs(self, clip: int) -> dict[str, Any]:
        """The attributes of a clip's segment (generator, goal, task, ...), JSON-encoded values decoded."""
        out: dict[str, Any] = {}
        for k, v in self._segment(self.clips[clip].segment).attrs.items():
            v = v.decode() if isinstance(v, bytes) else v
            if isinstance(v, str) and v[:1] in "[{":
                try:
                    v = json.loads(v)
                except json.JSONDecodeError:
                    pass
            out[k] = v
        return out

    def per_frame(self, clip: int, name: str) -> np.ndarray | None:
        """A per-frame array of the clip (``camera_pose``, ``arm_joints``, ``primitive_gt``, ...) or None."""
        c = self.clips[clip]
        seg = self._segment(c.segment)
        if name not in seg:
            return None
        return seg[name][c.start : c.start + c.length]

    def timestamps(self, clip: int) -> np.ndarray:
        c = self.clips[clip]
        return self._segment(c.segment)["timestamps"][c.start : c.start + c.length]

    def pair_sampler(
        self,
        k_seconds: tuple[float, float] = (1.0, 1.0),
        split: str | None = "train",
        clips: Sequence[int] | None = None,
    ) -> PairSampler:
        return PairSampler(self, k_seconds, split=split, clips=clips)

    def close(self) -> None:
        for f in self._handles.values():
            with contextlib.suppress(Exception):
                f.close()
        self._handles.clear()

    def __enter__(self) -> ClipStore:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class PairSampler:
    """Uniform random ``(o_t, o_{t+k})`` pairs over the frames of the chosen clips, O(1) per pair.

    ``k`` is drawn in seconds from ``k_seconds`` and converted with each clip's fps (at least one frame).
    A clip contributes every t with ``t + k_min`` inside it; ``k`` is clamped to the clip's end.
    """

    def __init__(
        self,
        store: ClipStore,
        k_seconds: tuple[float, float],
        split: str | None = "train",
        clips: Sequence[int] | None = None,
    ):
        lo, hi = float(k_seconds[0]), float(k_seconds[1])
        if not (0 < lo <= hi):
            raise StoreError(f"frame gap must satisfy 0 < k_min <= k_max seconds (got {lo}, {hi})")
        self.store = store
        ids = list(clips) if clips is not None else store.select(split=split)
        kmin = np.array([max(1, round(lo * store.clips[i].fps)) for i in ids], dtype=np.int64)
        kmax = np.array([max(1, round(hi * store.clips[i].fps)) for i in ids], dtype=np.int64)
        lengths = np.array([store.clips[i].length for i in ids], dtype=np.int64)
        starts = np.maximum(lengths - kmin, 0)  # valid t per clip
        keep = starts > 0
        self.clip_ids = np.array(ids, dtype=np.int64)[keep]
        self.kmin, self.kmax, self.n_t = kmin[keep], kmax[keep], starts[keep]
        if len(self.clip_ids) == 0:
            where = f"split '{split}'" if clips is None else "the chosen clips"
            raise StoreError(f"no clip of {where} in {store.path} is longer than the frame gap of {lo:g} s")
        # flat slot -> (clip, t): one int32 per valid start frame
        self._slot_clip = np.repeat(np.arange(len(self.clip_ids), dtype=np.int32), self.n_t)
        self._slot_t = (
            np.arange(len(self._slot_clip)) - np.repeat(np.cumsum(self.n_t) - self.n_t, self.n_t)
        ).astype(np.int32)

    def __len__(self) -> int:
        return len(self._slot_clip)

    def index(self, slot: int, u: float = 0.0) -> tuple[int, int, int]:
        """(clip index in the store, t, k) of ``slot``; ``u`` in [0, 1) picks k in its range."""
        j = int(self._slot_clip[slot])
        t = int(self._slot_t[slot])
        length = int(self.store.clips[int(self.clip_ids[j])].length)
        hi = min(int(self.kmax[j]), length - 1 - t)
        lo = min(int(self.kmin[j]), hi)
        k = lo + int(u * (hi - lo + 1)) if hi > lo else lo
        return int(self.clip_ids[j]), t, min(k, hi)

    def sample(self, rng: np.random.Generator) -> tuple[int, int, int]:
        return self.index(int(rng.integers(len(self))), float(rng.random()))

    def read(self, clip: int, t: int, k: int) -> tuple[np.ndarray, np.ndarray]:
        return self.store.read_pair(clip, t, k)


def _decode(a: np.ndarray) -> list[str]:
    return [x.decode("utf-8") if isinstance(x, bytes) else str(x) for x in a]


def _read_index(path: Path) -> tuple[dict[str, Any], list[ClipInfo], list[SourceRecord]]:
    try:
        with h5py.File(path, "r") as f:
            attrs = {k: (v.decode() if isinstance(v, bytes) else v) for k, v in f.attrs.items()}
            if attrs.get("schema") != SCHEMA:
                raise StoreError(f"{path} is not a wbvla clip store index")
            if int(attrs.get("schema_version", -1)) != SCHEMA_VERSION:
                raise StoreError(
                    f"clip store {path.parent} has schema version {attrs.get('schema_version')}; "
                    f"this wbvla reads version {SCHEMA_VERSION}"
                )
            g = f["clips"]
            n = int(g.attrs.get("count", 0))
            cols: dict[str, list[Any]] = {}
            for name in _STR_COLUMNS:
                cols[name] = _decode(g[name][:n]) if n else []
            for name in _INT_COLUMNS:
                cols[name] = [int(x) for x in g[name][:n]] if n else []
            for name in _FLOAT_COLUMNS:
                cols[name] = [float(x) for x in g[name][:n]] if n else []
            for name in _BOOL_COLUMNS:
                cols[name] = [bool(x) for x in g[name][:n]] if n else []
            intr = g["intrinsics"][:n] if n else np.zeros((0, 4))
            s = f["sources"]
            m = int(s.attrs.get("count", 0))
            sources = [
                SourceRecord(k, p, seg, int(fr))
                for k, p, seg, fr in zip(
                    _decode(s["key"][:m]) if m else [],
                    _decode(s["path"][:m]) if m else [],
                    _decode(s["segment"][:m]) if m else [],
                    s["frames"][:m] if m else [],
                    strict=True,
                )
            ]
    except StoreError:
        raise
    except (OSError, KeyError) as e:
        raise StoreError(f"clip store index {path} cannot be read: {e}") from None
    clips = []
    for i in range(n):
        row = {name: cols[name][i] for name in cols}
        intr_i = intr[i]
        row["intrinsics"] = None if np.isnan(intr_i).any() else tuple(float(x) for x in intr_i)
        clips.append(ClipInfo(**row))
    return attrs, clips, sources


# ----------------------------------------------------------------------------- writing
class StoreWriter:
    """Appends segments and their clips to a store; every commit leaves a complete, readable store."""

    def __init__(
        self,
        path: str | os.PathLike[str],
        height: int,
        width: int,
        val_fraction: float = 0.1,
        create: bool = True,
    ):
        self.path = Path(path)
        self.val_fraction = float(val_fraction)
        if (self.path / INDEX).is_file():
            self.attrs, self.clips, self.sources = _read_index(self.path / INDEX)
            if (int(self.attrs["height"]), int(self.attrs["width"])) != (height, width):
                raise StoreError(
                    f"clip store {self.path} holds {self.attrs['width']}x{self.attrs['height']} frames, "
                    f"not {width}x{height}"
                )
        elif create:
            self.attrs = {
                "schema": SCHEMA,
                "schema_version": SCHEMA_VERSION,
                "height": int(height),
                "width": int(width),
                "created": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
                "wbvla_version": __version__,
                "val_fraction": self.val_fraction,
            }
            self.clips, self.sources = [], []
        else:
            raise StoreError(f"clip store not found: {self.path}")
        (self.path / SEGMENTS).mkdir(parents=True, exist_ok=True)
        self._remove_leftovers()
        if not (self.path / INDEX).is_file():
            self._write_index()
        self._keys = {s.key for s in self.sources}
        self._clip_ids = {c.clip_id for c in self.clips}
        self.height, self.width = int(height), int(width)

    def _remove_leftovers(self) -> None:
        """Temporary files of a killed run, and segment files no index entry names."""
        named = {c.segment for c in self.clips} | {s.segment for s in self.sources}
        for p in (self.path / SEGMENTS).iterdir():
            if p.name.startswith(fsutil.TMP_PREFIX) or (p.suffix == ".h5" and p.stem not in named):
                p.unlink(missing_ok=True)
        for p in self.path.glob(fsutil.TMP_PREFIX + "*"):
            p.unlink(missing_ok=True)

    # queries
    def has_source(self, key: str) -> bool:
        return key in self._keys

    def unique_clip_id(self, base: str) -> str:
        cid, i = base, 1
        while cid in self._clip_ids:
            cid, i = f"{base}-{i}", i + 1
        return cid

    @property
    def frames_total(self) -> int:
        return int(sum(c.length for c in self.clips))

    # writing
    @contextlib.contextmanager
    def segment(self, name: str, attrs: Mapping[str, Any]) -> Iterator[SegmentWriter]:
        """Stream frames into a new segment. It appears under its name only when the block completes
        without an exception and without :meth:`SegmentWriter.abort`; otherwise nothing is left."""
        final = self.path / SEGMENTS / f"{name}.h5"
        if final.exists():
            raise StoreError(f"segment {name} already exists in {self.path}")
        tmp = final.with_name(f"{fsutil.TMP_PREFIX}{name}-{os.getpid()}.h5")
        w = SegmentWriter(tmp, self.height, self.width, attrs)
        try:
            yield w
        except BaseException:
            w.close()
            tmp.unlink(missing_ok=True)
            raise
        w.close()
        if w.aborted:
            tmp.unlink(missing_ok=True)
            return
        with open(tmp, "rb+") as fh:
            os.fsync(fh.fileno())
        os.replace(tmp, final)

    def add_segment(self, name: str, data: SegmentData) -> int:
        """Write a whole segment at once; returns its frame count."""
        with self.segment(name, data.attrs) as w:
            w.append(data.frames, data.timestamps, **data.per_frame)
        return len(data.frames)

    def commit(self, source: SourceRecord, clips: Sequence[ClipInfo]) -> list[ClipInfo]:
        """Record a written segment's clips and its source key, then rewrite the index atomically."""
        out = []
        for c in clips:
            c.clip_id = self.unique_clip_id(c.clip_id)
            c.split = split_for(c.clip_id, self.val_fraction)
            self._clip_ids.add(c.clip_id)
            out.append(c)
        self.clips.extend(out)
        self.sources.append(source)
        self._keys.add(source.key)
        self._write_index()
        return out

    def ensure_val(self) -> None:
        """With two clips or more, guarantee a non-empty val split (the clip of smallest hash)."""
        if len(self.clips) >= 2 and not any(c.split == "val" for c in self.clips):
            min(self.clips, key=lambda c: _clip_hash(c.clip_id)).split = "val"
            self._write_index()
        if len(self.clips) >= 2 and not any(c.split == "train" for c in self.clips):
            max(self.clips, key=lambda c: _clip_hash(c.clip_id)).split = "train"
            self._write_index()

    def _write_index(self) -> None:
        with fsutil.atomic_path(self.path / INDEX) as tmp, h5py.File(tmp, "w") as f:
            for k, v in self.attrs.items():
                f.attrs[k] = v
            g = f.create_group("clips")
            n = len(self.clips)
            g.attrs["count"] = n
            str_t = h5py.string_dtype("utf-8")
            rows = [asdict(c) for c in self.clips]
            for name in _STR_COLUMNS:
                g.create_dataset(name, data=np.array([r[name] for r in rows], dtype=object), dtype=str_t)
            for name in _INT_COLUMNS:
                g.create_dataset(name, data=np.array([r[name] for r in rows], dtype=np.int64))
            for name in _FLOAT_COLUMNS:
                g.create_dataset(name, data=np.array([r[name] for r in rows], dtype=np.float64))
            for name in _BOOL_COLUMNS:
                g.create_dataset(name, data=np.array([r[name] for r in rows], dtype=bool))
            intr = np.full((n, 4), np.nan)
            for i, r in enumerate(rows):
                if r["intrinsics"] is not None:
                    intr[i] = r["intrinsics"]
            g.create_dataset("intrinsics", data=intr)
            s = f.create_group("sources")
            s.attrs["count"] = len(self.sources)
            for name in ("key", "path", "segment"):
                s.create_dataset(
                    name, data=np.array([getattr(x, name) for x in self.sources], dtype=object), dtype=str_t
                )
            s.create_dataset("frames", data=np.array([x.frames for x in self.sources], dtype=np.int64))


class SegmentWriter:
    """Appends frames (and per-frame arrays) to one segment file in chunks of single frames."""

    def __init__(self, path: Path, height: int, width: int, attrs: Mapping[str, Any]):
        self.f = h5py.File(path, "w")
        for k, v in attrs.items():
            if v is None:
                continue
            self.f.attrs[k] = json.dumps(v) if isinstance(v, (dict, list, tuple)) else v
        self.f.attrs["schema"] = SCHEMA + "-segment"
        self.f.attrs["schema_version"] = SCHEMA_VERSION
        self.frames = self.f.create_dataset(
            "frames",
            shape=(0, height, width, 3),
            maxshape=(None, height, width, 3),
            dtype=np.uint8,
            chunks=(1, height, width, 3),
            **COMPRESSION,
        )
        self.timestamps = self.f.create_dataset("timestamps", shape=(0,), maxshape=(None,), dtype=np.float64)
        self._extra: dict[str, h5py.Dataset] = {}
        self.count = 0
        self.aborted = False
        self.hw = (height, width)

    def append(self, frames: np.ndarray, timestamps: np.ndarray, **per_frame: np.ndarray) -> None:
        frames = np.asarray(frames, dtype=np.uint8)
        if frames.ndim == 3:
            frames = frames[None]
        if frames.shape[1:] != (*self.hw, 3):
            raise StoreError(f"frames of shape {frames.shape[1:]} do not match the store's {(*self.hw, 3)}")
        n = len(frames)
        ts = np.atleast_1d(np.asarray(timestamps, dtype=np.float64))
        if len(ts) != n:
            raise ValueError("one timestamp per frame")
        end = self.count + n
        self.frames.resize(end, axis=0)
        self.frames[self.count : end] = frames
        self.timestamps.resize(end, axis=0)
        self.timestamps[self.count : end] = ts
        for name, arr in per_frame.items():
            arr = np.asarray(arr)
            if arr.ndim == 0 or len(arr) != n:
                arr = arr.reshape(n, *arr.shape[1:]) if arr.ndim else np.full(n, arr)
            ds = self._extra.get(name)
            if ds is None:
                if self.count:
                    raise ValueError(f"per-frame array {name} must be given from the first frame")
                ds = self.f.create_dataset(
                    name, shape=(0, *arr.shape[1:]), maxshape=(None, *arr.shape[1:]), dtype=arr.dtype
                )
                self._extra[name] = ds
            ds.resize(end, axis=0)
            ds[self.count : end] = arr
        self.count = end

    def set_attr(self, key: str, value: Any) -> None:
        self.f.attrs[key] = json.dumps(value) if isinstance(value, (dict, list, tuple)) else value

    def abort(self) -> None:
        """Drop this segment (a truncated video, say): nothing of it reaches the store."""
        self.aborted = True

    def close(self) -> None:
        with contextlib.suppress(Exception):
            self.f.close()
