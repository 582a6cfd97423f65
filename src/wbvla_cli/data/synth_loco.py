"""Synthetic egocentric locomotion video: a head-camera rig performing the eight primitives in random rooms.

Each clip is goal-directed, like the paper's collection protocol (Appendix A.1): a manipulable prop is
placed where the primitive ends (ahead of an advance, beside a sidestep along a table, at the heading a
turn ends on, low in front of a squat) and the rig moves toward it until near contact. The rig sits at
human or robot eye height with a downward pitch, and carries head bob (vertical at the step frequency,
lateral at half of it) and small random-walk jitter. Ground truth per frame: the camera pose
(x, y, z, qw, qx, qy, qz in the room frame) and the primitive code.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass

os.environ.setdefault("MUJOCO_GL", "egl")

import mujoco  # noqa: E402
import numpy as np  # noqa: E402

from wbvla_cli.data import primitives as P  # noqa: E402
from wbvla_cli.data.rooms import GOAL_KINDS, Room, build_room, intrinsics  # noqa: E402
from wbvla_cli.data.store import SegmentData  # noqa: E402
from wbvla_cli.errors import ConfigError  # noqa: E402

GENERATOR = "synthetic-loco"
GENERATOR_VERSION = 1


@dataclass(frozen=True)
class LocoSynthConfig:
    clip_seconds: float = 3.0
    fps: float = 15.0
    size: int = 128
    primitives: tuple[str, ...] = P.LOCOMOTION
    clips_per_room: int = 8
    eye: str = "mixed"  # human | robot | mixed
    bob: float = 1.0  # head-bob scale (0: none)
    jitter: float = 1.0  # random-walk jitter scale (0: none)

    def validate(self) -> None:
        if self.clip_seconds <= 0.5:
            raise ConfigError("clip seconds must be more than 0.5")
        if not 1 <= self.fps <= 120:
            raise ConfigError("synthetic fps must be in [1, 120]")
        if not 16 <= self.size <= 1024:
            raise ConfigError("--size must be in [16, 1024] for synthetic clips")
        if self.eye not in ("human", "robot", "mixed"):
            raise ConfigError("eye must be human, robot or mixed")
        for p in self.primitives:
            if P.normalize(p) in (P.MANIPULATE,):
                raise ConfigError(
                    "the loco generator performs locomotion primitives and still, not manipulate"
                )


def _profile(n: int, ramp: float = 0.15) -> np.ndarray:
    """Progress s in [0, 1] over n frames: a speed that ramps up, cruises and ramps down."""
    tau = np.linspace(0.0, 1.0, n)
    v = np.clip(np.minimum(tau / ramp, (1.0 - tau) / ramp), 0.0, 1.0)
    v = 0.5 - 0.5 * np.cos(np.pi * v)  # smooth ramps
    s = np.concatenate([[0.0], np.cumsum(0.5 * (v[1:] + v[:-1]))])
    return s / s[-1] if s[-1] > 0 else tau


def _quat(yaw: float, pitch: float, roll: float) -> np.ndarray:
    """Rz(yaw) Ry(pitch) Rx(roll) as (w, x, y, z); positive pitch looks down."""
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    return np.array(
        [
            cy * cp * cr + sy * sp * sr,
            cy * cp * sr - sy * sp * cr,
            cy * sp * cr + sy * cp * sr,
            sy * cp * cr - cy * sp * sr,
        ]
    )


@dataclass
class RigPlan:
    """A clip's camera trajectory in the rig's start frame and where its goal prop stands."""

    pos: np.ndarray  # (T, 3) in the start frame (x ahead, y left, z up)
    yaw: np.ndarray  # (T,)
    pitch: np.ndarray  # (T,)
    roll: np.ndarray  # (T,)
    goal: tuple[str, float, float, float]  # kind, x, y (start frame), table height (0: on the floor)
    extent: float  # how far from the start the path and the goal reach (m)


def plan_primitive(
    primitive: str,
    n: int,
    fps: float,
    rng: np.random.Generator,
    eye_height: float,
    pitch0: float,
    cfg: LocoSynthConfig,
) -> RigPlan:
    """The rig's motion for one primitive over ``n`` frames, in its start frame."""
    s = _profile(n)
    seconds = n / fps
    t = np.arange(n) / fps
    x = np.zeros(n)
    y = np.zeros(n)
    z = np.full(n, eye_height)
    yaw = np.zeros(n)
    pitch = np.full(n, pitch0)
    walking = 0.0  # head-bob amplitude scale
    kind = GOAL_KINDS[int(rng.integers(len(GOAL_KINDS)))]
    table_h = float(rng.uniform(0.55, 0.9)) if rng.random() < 0.7 else 0.0
    stop = float(rng.uniform(0.45, 0.7))  # distance to the goal at the end ("near contact")
    heading_noise = float(rng.normal(0.0, math.radians(4)))
    if primitive in ("advance", "retreat"):
        speed = float(rng.uniform(0.5, 1.0) if primitive == "advance" else rng.uniform(0.3, 0.6))
        dist = speed * seconds * 0.85
        sign = 1.0 if primitive == "advance" else -1.0
        x = sign * dist * s * math.cos(heading_noise)
        y = sign * dist * s * math.sin(heading_noise)
        gx = (dist + stop) if primitive == "advance" else stop
        goal = (kind, gx, float(rng.uniform(-0.15, 0.15)), table_h)
        walking = 1.0
    elif primitive in ("sidestep-left", "sidestep-right"):
        speed = float(rng.uniform(0.25, 0.5))
        dist = speed * seconds * 0.85
        sign = 1.0 if primitive == "sidestep-left" else -1.0
        y = sign * dist * s
        x = dist * s * math.sin(heading_noise) * 0.5
        table_h = float(rng.uniform(0.6, 0.9))
        goal = (kind, stop + 0.15, sign * dist, table_h)
        walking = 0.6
    elif primitive in ("turn-left", "turn-right"):
        rate = math.radians(float(rng.uniform(30.0, 60.0)))
        total = rate * seconds * 0.85
        sign = 1.0 if primitive == "turn-left" else -1.0
        yaw = sign * total * s
        neck = 0.1  # the eyes sit ahead of the turning axis
        x = neck * (np.cos(yaw) - 1.0)
        y = neck * np.sin(yaw)
        d = float(rng.uniform(1.0, 1.8))
        goal = (kind, d * math.cos(sign * total), d * math.sin(sign * total), table_h)
        walking = 0.3
    elif primitive in ("squat-down", "stand-up"):
        drop = float(rng.uniform(0.3, 0.55)) * (eye_height / 1.6)
        extra_pitch = math.radians(float(rng.uniform(8.0, 20.0)))
        frac = s if primitive == "squat-down" else 1.0 - s
        z = eye_height - drop * frac
        pitch = pitch0 + extra_pitch * frac
        x = 0.05 * frac  # the head leans forward a little
        goal = (kind, float(rng.uniform(0.6, 0.9)), float(rng.uniform(-0.2, 0.2)), 0.0)
    elif primitive == P.STILL:
        goal = (kind, float(rng.uniform(0.8, 2.0)), float(rng.uniform(-0.5, 0.5)), table_h)
    else:  # pragma: no cover - validated before
        raise ConfigError(f"the loco generator cannot perform {primitive!r}")
    roll = np.zeros(n)
    if walking > 0 and cfg.bob > 0:
        f_step = float(rng.uniform(1.6, 2.2))
        ph = float(rng.uniform(0, 2 * math.pi))
        speed_scale = np.gradient(s) / max(np.gradient(s).max(), 1e-9)
        az = walking * cfg.bob * float(rng.uniform(0.01, 0.025))
        ay = walking * cfg.bob * float(rng.uniform(0.008, 0.02))
        z = z + az * speed_scale * np.sin(2 * math.pi * f_step * t + ph)
        lateral = ay * speed_scale * np.sin(math.pi * f_step * t + ph)
        y = y + lateral * np.cos(yaw)
        x = x - lateral * np.sin(yaw)
        roll = roll + walking * cfg.bob * math.radians(1.0) * speed_scale * np.sin(math.pi * f_step * t + ph)
        pitch = pitch + walking * cfg.bob * math.radians(0.6) * speed_scale * np.sin(
            2 * math.pi * f_step * t + ph
        )
    if cfg.jitter > 0:
        sd = cfg.jitter * math.radians(0.08)
        yaw = yaw + np.cumsum(rng.normal(0, sd, n))
        pitch = pitch + np.cumsum(rng.normal(0, sd, n))
        roll = roll + np.cumsum(rng.normal(0, sd, n))
        jitter_pos = np.cumsum(rng.normal(0, cfg.jitter * 0.0008, (n, 3)), axis=0)
        x, y, z = x + jitter_pos[:, 0], y + jitter_pos[:, 1], z + jitter_pos[:, 2]
    pos = np.stack([x, y, z], axis=1)
    extent = float(max(np.hypot(pos[:, 0], pos[:, 1]).max(), math.hypot(goal[1], goal[2])) + 0.5)
    return RigPlan(pos=pos, yaw=yaw, pitch=pitch, roll=roll, goal=goal, extent=extent)


class LocoGenerator:
    """Renders clips; one room (model and renderer) serves ``clips_per_room`` consecutive clips."""

    def __init__(self, cfg: LocoSynthConfig, seed: int):
        cfg.validate()
        self.cfg = cfg
        self.seed = int(seed)
        self._room: Room | None = None
        self._room_id = -1
        self._renderer: mujoco.Renderer | None = None
        self._data: mujoco.MjData | None = None

    def _room_for(self, index: int) -> tuple[Room, mujoco.Renderer, mujoco.MjData]:
        room_id = index // max(self.cfg.clips_per_room, 1)
        if room_id != self._room_id or self._room is None:
            self.close()
            rseed = int(np.random.SeedSequence([self.seed, room_id, 1]).generate_state(1)[0])
            self._room = build_room(rseed, size=self.cfg.size)
            self._renderer = mujoco.Renderer(self._room.model, height=self.cfg.size, width=self.cfg.size)
            self._data = mujoco.MjData(self._room.model)
            self._room_id = room_id
        assert self._renderer is not None and self._data is not None
        return self._room, self._renderer, self._data

    def primitive_for(self, index: int) -> str:
        prims = [P.normalize(p) for p in self.cfg.primitives]
        return prims[index % len(prims)]

    def clip(self, index: int) -> SegmentData:
        cfg = self.cfg
        room, renderer, data = self._room_for(index)
        rng = np.random.default_rng(np.random.SeedSequence([self.seed, index, 2]))
        primitive = self.primitive_for(index)
        n = max(2, int(round(cfg.clip_seconds * cfg.fps)))
        robot_eye = cfg.eye == "robot" or (cfg.eye == "mixed" and rng.random() < 0.5)
        eye_h = float(rng.uniform(1.1, 1.35) if robot_eye else rng.uniform(1.5, 1.75))
        pitch0 = math.radians(float(rng.uniform(5.0, 25.0)))
        plan = plan_primitive(primitive, n, cfg.fps, rng, eye_h, pitch0, cfg)
        hx, hy = room.half_extent
        # a start pose that keeps the path and the goal inside the room
        for _ in range(100):
            heading = float(rng.uniform(-math.pi, math.pi))
            margin = plan.extent
            if margin > min(hx, hy) * 1.9:
                margin = min(hx, hy) * 1.9
            sx = float(rng.uniform(-hx + 0.4, hx - 0.4))
            sy = float(rng.uniform(-hy + 0.4, hy - 0.4))
            ch, sh = math.cos(heading), math.sin(heading)
            pts = np.concatenate([plan.pos[:, :2], [[plan.goal[1], plan.goal[2]]]])
            wx = sx + ch * pts[:, 0] - sh * pts[:, 1]
            wy = sy + sh * pts[:, 0] + ch * pts[:, 1]
            # and room to see: the wall ahead at least 1 m beyond the goal
            ahead_x = sx + ch * (plan.goal[1] + 1.0)
            ahead_y = sy + sh * (plan.goal[1] + 1.0)
            if (
                np.all(np.abs(wx) < hx - 0.35)
                and np.all(np.abs(wy) < hy - 0.35)
                and abs(ahead_x) < hx
                and abs(ahead_y) < hy
            ):
                break
        ch, sh = math.cos(heading), math.sin(heading)
        kind, gx, gy, table_h = plan.goal
        room.place_goal(
            data,
            kind,
            sx + ch * gx - sh * gy,
            sy + sh * gx + ch * gy,
            heading + math.atan2(gy, gx) + float(rng.uniform(-0.3, 0.3)),
            table_h,
        )
        # per-clip colour of the goal prop and lighting level
        for g in range(room.model.ngeom):
            if room.model.geom_bodyid[g] == room.model.body(f"goal_{kind}").id:
                room.model.geom_rgba[g, :3] = rng.uniform(0.1, 0.95, 3)
        room.model.light_diffuse[:] = rng.uniform(0.3, 0.7, (room.model.nlight, 1))
        frames = np.empty((n, cfg.size, cfg.size, 3), dtype=np.uint8)
        poses = np.empty((n, 7))
        for i in range(n):
            px, py, pz = plan.pos[i]
            wpos = np.array([sx + ch * px - sh * py, sy + sh * px + ch * py, pz])
            q = _quat(heading + plan.yaw[i], plan.pitch[i], plan.roll[i])
            data.mocap_pos[room.rig_mocap] = wpos
            data.mocap_quat[room.rig_mocap] = q
            mujoco.mj_kinematics(room.model, data)
            mujoco.mj_camlight(room.model, data)
            renderer.update_scene(data, camera=room.camera)
            frames[i] = renderer.render()
            poses[i, :3], poses[i, 3:] = wpos, q
        intr = intrinsics(room.fovy_deg, cfg.size, cfg.size)
        attrs = {
            "source_kind": "synthetic",
            "generator": GENERATOR,
            "generator_version": GENERATOR_VERSION,
            "seed": self.seed,
            "index": int(index),
            "primitive": primitive,
            "eye_height_m": eye_h,
            "pitch_deg": math.degrees(pitch0),
            "fovy_deg": room.fovy_deg,
            "intrinsics": list(intr),
            "goal": [kind, gx, gy, table_h],
            "fps": cfg.fps,
        }
        return SegmentData(
            frames=frames,
            timestamps=np.arange(n) / cfg.fps,
            attrs=attrs,
            per_frame={
                "camera_pose": poses.astype(np.float32),
                "primitive_gt": np.full(n, P.code(primitive), dtype=np.int8),
            },
        )

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
        self._renderer = None
        self._room = None
        self._room_id = -1
