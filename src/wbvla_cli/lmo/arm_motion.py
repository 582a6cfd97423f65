"""Arm disturbances for the LMO policy: random pose targets (Stage I) and replayed arm-motion clips (Stage II).

Clip files use AgiBot World's ``aligned_joints.h5`` layout: ``state/joint/position`` (T x 14, left arm joints
0-6 then right arm 0-6, radians) and optionally ``timestamp`` (T, seconds; 30 Hz is assumed without it).
A file written by :func:`write_clip_file` concatenates several clips and adds ``wbvla/clip_starts`` and
``wbvla/clip_names`` so that readers can split it; a plain AgiBot file is one clip. The 14 columns map to the
robot's ``arms`` group in order.

Replay (paper App. A.2): a segment of length L ~ U[0.8, 2.5] s is cut from a clip and played with a time warp
omega_{i+1} = min(L, omega_i + (gamma + delta_i) dt), gamma ~ U[0.8, 1.5], delta_i ~ U[-0.25, 0.25];
targets are q_arm(omega_i) + N(0, sigma^2), sigma = 0.05. ``speed`` and ``amplitude`` scale the playback rate and
the deviation from the default pose (the CoM-sway protocol uses 2.0 and 1.5).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from wbvla_cli.arrays import arrays_of
from wbvla_cli.contracts import ARM_DOF
from wbvla_cli.errors import ConfigError

DATASET = "state/joint/position"
DEFAULT_FPS = 30.0
PRIMITIVES = ("reach", "lift", "carry", "push", "wave")


@dataclass
class ClipLibrary:
    """Clips (list of (T_i, A) arrays, radians) sampled at ``fps``, with names."""

    clips: list[np.ndarray]
    names: list[str]
    fps: float
    source: str = "generated"

    @property
    def width(self) -> int:
        return int(self.clips[0].shape[1])

    @property
    def frames(self) -> int:
        return int(sum(len(c) for c in self.clips))


def _check_positions(pos: np.ndarray, where: str, width: int | None) -> None:
    if pos.ndim != 2:
        raise ConfigError(f"{where}: {DATASET} must be 2-D (T x 14), got shape {pos.shape}")
    if width is not None and pos.shape[1] != width:
        raise ConfigError(
            f"{where}: {DATASET} has {pos.shape[1]} joints per row, the robot's arms need {width}"
        )
    if len(pos) < 2:
        raise ConfigError(f"{where}: {DATASET} has fewer than 2 frames")
    if not np.isfinite(pos).all():
        bad = int(np.argwhere(~np.isfinite(pos))[0, 0])
        raise ConfigError(f"{where}: {DATASET} holds NaN or infinite values (first at frame {bad})")


def read_clip_file(path: str | Path, width: int | None = 14) -> ClipLibrary:
    """Read one ``aligned_joints.h5``-layout file, or every ``*.h5`` under a directory."""
    import h5py

    p = Path(path)
    if not p.exists():
        raise ConfigError(f"arm-motion file not found: {p}")
    files = sorted(p.rglob("*.h5")) if p.is_dir() else [p]
    if not files:
        raise ConfigError(f"arm-motion directory {p} holds no .h5 files")
    clips: list[np.ndarray] = []
    names: list[str] = []
    fps_seen: list[float] = []
    for f in files:
        try:
            with h5py.File(f, "r") as h:
                if DATASET not in h:
                    raise ConfigError(f"arm-motion file {f}: no dataset '{DATASET}'")
                pos = np.asarray(h[DATASET][()], dtype=np.float64)
                ts = np.asarray(h["timestamp"][()], dtype=np.float64) if "timestamp" in h else None
                starts = np.asarray(h["wbvla/clip_starts"][()]) if "wbvla/clip_starts" in h else None
                cnames = (
                    [n.decode() if isinstance(n, bytes) else str(n) for n in h["wbvla/clip_names"][()]]
                    if "wbvla/clip_names" in h
                    else None
                )
        except OSError as e:
            raise ConfigError(
                f"arm-motion file {f} cannot be read as HDF5: {str(e).splitlines()[0]}"
            ) from None
        _check_positions(pos, f"arm-motion file {f}", width)
        fps = DEFAULT_FPS
        if ts is not None and len(ts) == len(pos) and len(ts) > 1:
            dt = np.median(np.diff(ts))
            if not (np.isfinite(dt) and dt > 0):
                raise ConfigError(f"arm-motion file {f}: timestamps are not increasing")
            fps = (
                float(1.0 / dt) if dt < 10 else float(1e9 / dt)
            )  # seconds, or nanoseconds as in AgiBot World
        fps_seen.append(fps)
        if starts is not None:
            bounds = list(starts.astype(int)) + [len(pos)]
            for i in range(len(bounds) - 1):
                clips.append(pos[bounds[i] : bounds[i + 1]])
                names.append(cnames[i] if cnames and i < len(cnames) else f"{f.stem}_{i}")
        else:
            clips.append(pos)
            names.append(f.stem)
    if max(fps_seen) - min(fps_seen) > 1e-3 * max(fps_seen):
        raise ConfigError(f"arm-motion files under {p} have different frame rates")
    return ClipLibrary(clips=clips, names=names, fps=fps_seen[0], source=str(p))


def write_clip_file(path: str | Path, lib: ClipLibrary) -> Path:
    """Write a library in the ``aligned_joints.h5`` layout (concatenated, with clip boundaries)."""
    import h5py

    from wbvla_cli.fsutil import atomic_path

    pos = np.concatenate(lib.clips, axis=0)
    starts = np.cumsum([0] + [len(c) for c in lib.clips[:-1]])
    out = Path(path)
    with atomic_path(out) as tmp:
        with h5py.File(tmp, "w") as h:
            h.create_dataset(DATASET, data=pos.astype(np.float64), compression="gzip", shuffle=True)
            h.create_dataset("timestamp", data=np.arange(len(pos)) / lib.fps)
            h.create_dataset("wbvla/clip_starts", data=starts.astype(np.int64))
            h.create_dataset("wbvla/clip_names", data=np.array([n.encode() for n in lib.names]))
            h.attrs["generator"] = "wbvla arm-motion library"
            h.attrs["fps"] = lib.fps
    return out


def _min_jerk(x: np.ndarray) -> np.ndarray:
    x = np.clip(x, 0.0, 1.0)
    return x**3 * (10 - 15 * x + 6 * x * x)


def _keyframes(keys: list[np.ndarray], seg_s: float, fps: float, mean_speed: float = 2.5) -> np.ndarray:
    """Minimum-jerk interpolation through keyframes, at least ``seg_s`` seconds apart and slow enough that
    no joint moves faster than ``mean_speed`` rad/s on average over a segment (peak 1.875x that)."""
    out = [keys[0][None]]
    for a, b in zip(keys[:-1], keys[1:], strict=True):
        dur = max(seg_s, float(np.abs(b - a).max()) / mean_speed)
        n = max(2, int(round(dur * fps)))
        s = _min_jerk(np.arange(1, n + 1) / n)[:, None]
        out.append(a + (b - a) * s)
    return np.concatenate(out, axis=0)


def generate_library(
    default: np.ndarray,
    lower: np.ndarray,
    upper: np.ndarray,
    seed: int = 0,
    per_primitive: int = 4,
    fps: float = DEFAULT_FPS,
) -> ClipLibrary:
    """Smooth two-arm clips (reach, lift, carry, push, wave) about ``default`` (14,), inside [lower, upper].

    Offsets are expressed for the X2/G1 arm layout (shoulder pitch, roll, yaw, elbow, three wrist joints per
    arm, left then right); a roll or yaw offset is mirrored for the right arm.
    """
    rng = np.random.default_rng(seed)
    A = len(default)
    if A != ARM_DOF:
        raise ConfigError(f"the built-in arm-motion generator needs 14 arm joints, the robot has {A}")
    lo = lower + 0.05 * (upper - lower)
    hi = upper - 0.05 * (upper - lower)
    mirror = np.array(
        [1, -1, -1, 1, -1, 1, -1], dtype=float
    )  # right-arm sign of (pitch, roll, yaw, elbow, wy, wp, wr)

    def pose(left: np.ndarray, right: np.ndarray | None = None) -> np.ndarray:
        right = left if right is None else right
        q = default + np.concatenate([left, right * mirror])
        return np.clip(q, lo, hi)

    clips, names = [], []
    for kind in PRIMITIVES:
        for k in range(per_primitive):
            j = rng.uniform(0.7, 1.3)
            z = np.zeros(7)
            if kind == "reach":  # both arms forward, elbows extend, then back
                fwd = np.array([-0.9, 0.1, 0.0, -0.4, 0.0, 0.2, 0.0]) * j
                keys = [pose(z), pose(fwd), pose(fwd * 1.05), pose(z)]
                seg = rng.uniform(0.8, 1.3)
            elif kind == "lift":  # arms forward and low, then raised
                low = np.array([-0.5, 0.05, 0.0, 0.3, 0.0, 0.0, 0.0]) * j
                up = np.array([-1.4, 0.05, 0.0, 0.6, 0.0, -0.3, 0.0]) * j
                keys = [pose(z), pose(low), pose(up), pose(up), pose(z)]
                seg = rng.uniform(0.7, 1.1)
            elif kind == "carry":  # hold an object in front and sway it
                hold = np.array([-0.8, 0.0, 0.3, 0.9, 0.0, 0.0, 0.0]) * j
                sway = np.array([0.0, 0.15, 0.2, 0.0, 0.3, 0.0, 0.0])
                keys = [
                    pose(z),
                    pose(hold),
                    pose(hold + sway, hold - sway),
                    pose(hold - sway, hold + sway),
                    pose(hold),
                    pose(z),
                ]
                seg = rng.uniform(0.6, 1.0)
            elif kind == "push":  # both arms thrust forward, elbows straighten
                bent = np.array([-0.6, 0.1, 0.0, 1.2, 0.0, 0.0, 0.0]) * j
                thrust = np.array([-1.2, 0.1, 0.0, -0.5, 0.0, 0.3, 0.0]) * j
                keys = [pose(z), pose(bent), pose(thrust), pose(bent), pose(thrust), pose(z)]
                seg = rng.uniform(0.4, 0.8)
            else:  # wave: one arm up and oscillating
                up = np.array([-2.0, 0.6, 0.0, 0.8, 0.0, 0.0, 0.0]) * j
                a = np.array([0.0, 0.35, 0.0, 0.3, 0.0, 0.3, 0.0])
                side = k % 2
                seq = [z, up, up + a, up - a, up + a, up - a, z]
                keys = [pose(s, z) if side == 0 else pose(z, s) for s in seq]
                seg = rng.uniform(0.35, 0.6)
            clips.append(_keyframes(keys, seg, fps))
            names.append(f"{kind}_{k}")
    return ClipLibrary(clips=clips, names=names, fps=fps)


def clips_from_demos(paths: list[str | Path], robot: str, arm_joints: int = ARM_DOF,
                     fps: float = DEFAULT_FPS, per_store: int | None = None) -> ClipLibrary:  # fmt: skip
    """The measured arm trajectories of teleoperated task demonstrations (clip stores written by
    ``collect-ego --synthetic teleop``: one clip per episode, ``arm_joints`` per 10 Hz step), resampled to ``fps``
    so that they mix with the built-in library or AgiBot files in one directory. Stage II then replays the
    arm motion of the tasks the controller serves (one arm held out with a load for seconds, both arms low in
    a squat), as the paper replays AgiBot World's manipulation trajectories. Every episode counts, failed or
    not: its arm motion is what a controller underneath meets. ``per_store``: the first that many episodes of
    each store."""
    from wbvla_cli.data.store import ClipStore

    clips: list[np.ndarray] = []
    names: list[str] = []
    for path in paths:
        with ClipStore(path) as st:
            idx = st.select(domain="task")[:per_store]
            if not idx:
                raise ConfigError(f"store {st.path} holds no task demonstrations (domain 'task' clips)")
            for ci in idx:
                a, clip = st.segment_attrs(ci), st.clips[ci]
                if str(a.get("robot", robot)) != robot:
                    raise ConfigError(f"store {st.path} holds demonstrations of robot '{a.get('robot')}', "
                                      f"not '{robot}'")  # fmt: skip
                q = st.per_frame(ci, "arm_joints")
                if q is None:
                    raise ConfigError(f"store {st.path}: clip {clip.clip_id} has no 'arm_joints' array")
                q = np.asarray(q, dtype=np.float64).reshape(len(q), -1)
                _check_positions(q, f"store {st.path}, clip {clip.clip_id} 'arm_joints'", arm_joints)
                t_in = np.arange(len(q)) / clip.fps
                t_out = np.arange(0.0, t_in[-1] + 1e-9, 1.0 / fps)
                clips.append(np.stack([np.interp(t_out, t_in, q[:, j]) for j in range(q.shape[1])], axis=1))
                names.append(f"{a.get('task', 'task')}_{clip.clip_id}")
    return ClipLibrary(clips=clips, names=names, fps=fps, source=", ".join(str(p) for p in paths))


class ClipPlayer:
    """Replays time-warped clip segments for N envs. ``step()`` returns arm targets (N, A)."""

    def __init__(
        self,
        lib: ClipLibrary,
        num_envs: int,
        control_dt: float,
        rng: Any,
        default: np.ndarray,
        *,
        segment_s: tuple[float, float] = (0.8, 2.5),
        rate: tuple[float, float] = (0.8, 1.5),
        rate_jitter: float = 0.25,
        noise_std: float = 0.05,
        speed: float = 1.0,
        amplitude: float | tuple[float, float] = 1.0,
    ):
        # rng: a numpy Generator (numpy arrays) or an Arrays (its backend and its draws)
        self.lib, self.dt = lib, control_dt
        self.A = A = arrays_of(rng)
        self.data = A.asarray(np.concatenate(lib.clips, axis=0))  # (F, A)
        lens = np.array([len(c) for c in lib.clips])
        self.starts = A.index(np.concatenate([[0], np.cumsum(lens)[:-1]]))
        self.durations = A.asarray((lens - 1) / lib.fps)
        self.default = A.asarray(np.asarray(default, dtype=np.float64))
        self.segment_s, self.rate, self.jitter, self.noise = segment_s, rate, rate_jitter, noise_std
        # amplitude: one scale, or a range drawn per segment
        self.speed = speed
        lo, hi = (amplitude, amplitude) if isinstance(amplitude, (int, float)) else amplitude
        self.amp_range: tuple[float, float] = (float(lo), float(hi))
        n = num_envs
        self.amplitude = A.full((n, 1), self.amp_range[0])
        self.clip = A.zeros_int(n)
        self.t0 = A.zeros(n)
        self.omega = A.zeros(n)
        self.length = A.full(n, 1.0)
        self.gamma = A.full(n, 1.0)
        self.reset(A.arange(n))

    def reset(self, ids) -> None:
        n, A = len(ids), self.A
        if n == 0:
            return
        clip = A.integers(0, len(self.lib.clips), size=n)
        dur = self.durations[clip]
        L = A.xp.minimum(A.uniform(*self.segment_s, size=n), dur)
        self.clip[ids] = clip
        self.length[ids] = L
        self.t0[ids] = A.uniform(0.0, 1.0, size=n) * (dur - L)
        self.omega[ids] = 0.0
        self.gamma[ids] = A.uniform(*self.rate, size=n)
        if self.amp_range[1] > self.amp_range[0]:
            self.amplitude[ids, 0] = A.uniform(*self.amp_range, size=n)

    def positions(self, ids=None):
        """Noise-free clip positions at the current warp (n, A), amplitude-scaled about the default."""
        xp = self.A.xp
        ids = self.A.arange(len(self.clip)) if ids is None else ids
        f = (self.t0[ids] + self.omega[ids]) * self.lib.fps
        i0 = xp.astype(xp.floor(f), xp.int64)
        frac = (f - i0)[:, None]
        clip = self.clip[ids]
        last = self.starts[clip] + xp.astype(xp.round(self.durations[clip] * self.lib.fps), xp.int64)
        a = xp.minimum(self.starts[clip] + i0, last)
        b = xp.minimum(a + 1, last)
        q = self.data[a] * (1 - frac) + self.data[b] * frac
        return self.default + self.amplitude[ids] * (q - self.default)

    def step(self):
        A, n = self.A, len(self.clip)
        delta = A.uniform(-self.jitter, self.jitter, size=n)
        self.omega = A.xp.minimum(self.length, self.omega + (self.gamma + delta) * self.speed * self.dt)
        q = self.positions()
        done = A.flatnonzero(self.omega >= self.length - 1e-9)
        self.reset(done)
        return q + A.normal(self.noise, q.shape) if self.noise > 0 else q


class RandomArmTargets:
    """Stage I (HOMIE-style): pose targets resampled every ``interval_s`` and interpolated linearly.

    A target is ``default + c * (u - default)`` with u uniform in the joint range, so the curriculum factor
    ``c`` in [0, 1] widens the explored range from the default pose to the full range.
    """

    def __init__(self, num_envs: int, control_dt: float, rng, default, lower, upper, interval_s: float = 1.0):
        self.dt = control_dt
        self.A = A = arrays_of(rng)
        self.default = A.asarray(np.asarray(default, dtype=np.float64))
        lo, hi = np.asarray(lower, dtype=np.float64), np.asarray(upper, dtype=np.float64)
        self.lower: Any = lo if A.is_numpy else A.asarray(lo)
        self.upper: Any = hi if A.is_numpy else A.asarray(hi)
        self.steps = max(1, int(round(interval_s / control_dt)))
        self.prev = A.zeros((num_envs, len(self.default))) + self.default
        self.next = A.copy(self.prev)
        self.k = A.zeros_int(num_envs)
        self.factor = 0.0

    def _draw(self, n: int):
        u = self.A.uniform(self.lower, self.upper, size=(n, len(self.default)))
        return self.default + self.factor * (u - self.default)

    def reset(self, ids: np.ndarray) -> None:
        self.prev[ids] = self.default
        self.next[ids] = self._draw(len(ids))
        self.k[ids] = 0

    def step(self) -> np.ndarray:
        self.k += 1
        w = (self.k / self.steps)[:, None]
        q = self.prev + (self.next - self.prev) * self.A.xp.clip(w, max=1.0)
        roll = self.A.flatnonzero(self.k >= self.steps)
        if len(roll):
            self.prev[roll] = self.next[roll]
            self.next[roll] = self._draw(len(roll))
            self.k[roll] = 0
        return q
