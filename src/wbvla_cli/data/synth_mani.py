"""Synthetic in-place manipulation video, AgiBot-World-like: the robot's head camera over a table while
its arms reach, grasp, lift and place objects.

The robot stands still (its base and legs at the default pose; only the arms move), so the head camera
is static, like AgiBot World's head_color view. Each clip is one pick-and-place by the left or the right
arm, planned in Cartesian waypoints (above the object, down, grasp, lift, carry, down, release, retract)
and followed with differential IK (:mod:`wbvla_cli.sim.ik`). A grasped object is carried rigidly with the
grasp site (the same kinematic attachment for every clip). Stored per frame: the 14 arm joint positions
(left arm 0-6, right arm 0-6, AgiBot World's order) and the two gripper openings; per clip: the
instruction text.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass

os.environ.setdefault("MUJOCO_GL", "egl")

import mujoco  # noqa: E402
import numpy as np  # noqa: E402

from wbvla_cli.contracts import ARM_DOF
from wbvla_cli.data import primitives as P  # noqa: E402
from wbvla_cli.data.store import SegmentData  # noqa: E402
from wbvla_cli.errors import ConfigError  # noqa: E402
from wbvla_cli.robots import registry  # noqa: E402
from wbvla_cli.sim.ik import SiteIK  # noqa: E402
from wbvla_cli.sim.scene import Prop, SceneSpec, scene_mjspec  # noqa: E402

GENERATOR = "synthetic-mani"
GENERATOR_VERSION = 1
OBJECTS = ("box", "paper_bag", "basket")
COLOURS = {
    "red": (0.8, 0.15, 0.12),
    "green": (0.2, 0.65, 0.25),
    "blue": (0.15, 0.3, 0.8),
    "yellow": (0.9, 0.8, 0.15),
    "white": (0.9, 0.9, 0.88),
    "orange": (0.95, 0.5, 0.1),
}
OBJECT_WORDS = {"box": "box", "paper_bag": "paper bag", "basket": "basket"}


@dataclass(frozen=True)
class ManiSynthConfig:
    robot: str = "x2"
    clip_seconds: float = 4.0
    fps: float = 15.0
    size: int = 128
    clips_per_scene: int = 8

    def validate(self) -> None:
        if self.clip_seconds <= 1.0:
            raise ConfigError("manipulation clips need more than 1 s")
        if not 1 <= self.fps <= 120:
            raise ConfigError("synthetic fps must be in [1, 120]")
        if not 16 <= self.size <= 1024:
            raise ConfigError("--size must be in [16, 1024] for synthetic clips")


def _three(a) -> tuple[float, float, float]:
    x, y, z = (float(v) for v in a)
    return (x, y, z)


def _smooth(u: float) -> float:
    u = min(max(u, 0.0), 1.0)
    return u * u * (3 - 2 * u)


class ManiGenerator:
    def __init__(self, cfg: ManiSynthConfig, seed: int):
        cfg.validate()
        self.cfg = cfg
        self.seed = int(seed)
        self.robot = registry.get(cfg.robot)
        if len(self.robot.arms) != ARM_DOF:
            raise ConfigError(
                f"the manipulation generator needs two 7-joint arms; robot '{self.robot.name}' has {len(self.robot.arms)} arm joints"
            )
        self._scene_id = -1
        self._renderer: mujoco.Renderer | None = None

    # ------------------------------------------------------------------ scene
    def _build(self, scene_id: int) -> None:
        rng = np.random.default_rng(np.random.SeedSequence([self.seed, scene_id, 11]))
        self.table_h = float(rng.uniform(0.68, 0.78))
        self.table_x = float(rng.uniform(0.18, 0.24))  # the table top's near edge, m ahead of the pelvis
        props = [
            Prop(
                "table",
                (self.table_x + 0.3, 0.0),
                size=(0.32, 0.6, self.table_h / 2),
                rgba=(*_three(rng.uniform(0.3, 0.8, 3)), 1.0),
                name="table",
            )
        ]
        self.objects = []
        for i in range(3):
            kind = OBJECTS[int(rng.integers(len(OBJECTS)))]
            half = _three(rng.uniform([0.03, 0.03, 0.035], [0.05, 0.055, 0.07]))
            colour = list(COLOURS)[int(rng.integers(len(COLOURS)))]
            name = f"obj{i}"
            props.append(
                Prop(kind, (0.0, 0.0), z=self.table_h, size=half, rgba=(*COLOURS[colour], 1.0), name=name)
            )
            self.objects.append((name, kind, colour, half))
        ms = scene_mjspec(self.robot, SceneSpec(props=tuple(props)))
        # the head looks down at the table (AgiBot World's head view): pitch the head camera to ~50 degrees
        pitch = math.radians(float(rng.uniform(45.0, 55.0)))
        for cam in ms.cameras:
            if cam.name == self.robot.head_camera.name:
                cam.alt.type = mujoco.mjtOrientation.mjORIENTATION_XYAXES
                cam.alt.xyaxes = [0.0, -1.0, 0.0, math.sin(pitch), 0.0, math.cos(pitch)]
        ms.visual.global_.offwidth = max(self.cfg.size, 64)
        ms.visual.global_.offheight = max(self.cfg.size, 64)
        floor_rgb = [float(c) for c in rng.uniform(0.2, 0.7, 3)]
        for t in ms.textures:
            if t.name == "wbvla_floor_tex":
                t.rgb1 = floor_rgb
                t.rgb2 = [c * 0.8 for c in floor_rgb]
        self.model = ms.compile()
        self.data = mujoco.MjData(self.model)
        m = self.model
        self.base_adr = int(m.jnt_qposadr[m.body(self.robot.pelvis).jntadr[0]])
        self.arm_adr = np.array([m.jnt_qposadr[m.joint(j).id] for j in self.robot.arms])
        self.grip_adr = np.array([m.jnt_qposadr[m.joint(j).id] for j in self.robot.grippers])
        grip_rng = np.array([m.jnt_range[m.joint(j).id] for j in self.robot.grippers])
        self.grip_open, self.grip_closed = grip_rng[:, 1], grip_rng[:, 0]
        self.mirror_adr = [
            int(m.jnt_qposadr[m.joint(f"{g}_mirror").id])
            if f"{g}_mirror" in [m.joint(k).name for k in range(m.njnt)]
            else -1
            for g in self.robot.grippers
        ]
        self.obj_adr = {name: int(m.jnt_qposadr[m.body(name).jntadr[0]]) for name, *_ in self.objects}
        sides = ("left", "right")
        self.ik = {
            s: SiteIK(m, f"{s}_grasp", self.robot.arms[7 * k : 7 * k + 7], posture_gain=0.1)
            for k, s in enumerate(sides)
        }
        self.default = self.robot.default_vector()
        if self._renderer is not None:
            self._renderer.close()
        self._renderer = mujoco.Renderer(m, height=self.cfg.size, width=self.cfg.size)
        self._scene_id = scene_id

    def _reset_robot(self) -> None:
        d, m = self.data, self.model
        d.qpos[:] = m.qpos0
        qadr = [m.jnt_qposadr[m.joint(j).id] for j in self.robot.actuated_joints]
        d.qpos[qadr] = self.default
        d.qpos[self.base_adr : self.base_adr + 3] = [0.0, 0.0, 0.0]
        mujoco.mj_kinematics(m, d)
        # stand on the floor: lift the base until the lowest foot touches z = 0
        feet_z = min(d.xpos[m.body(f).id][2] for f in self.robot.feet)
        d.qpos[self.base_adr + 2] = -feet_z + 0.06
        d.qpos[self.base_adr + 3 : self.base_adr + 7] = [1, 0, 0, 0]
        for k in range(2):
            d.qpos[self.grip_adr[k]] = self.grip_open[k]
            if self.mirror_adr[k] >= 0:
                d.qpos[self.mirror_adr[k]] = self.grip_open[k]
        mujoco.mj_kinematics(m, d)

    def _place_objects(self, rng: np.random.Generator) -> dict[str, np.ndarray]:
        spots: list[np.ndarray] = []
        pos = {}
        for name, _kind, _c, half in self.objects:
            for _ in range(50):
                xy = np.array([self.table_x + rng.uniform(0.12, 0.28), rng.uniform(-0.17, 0.17)])
                if all(np.linalg.norm(xy - s) > 0.11 for s in spots):
                    break
            spots.append(xy)
            p = np.array([xy[0], xy[1], self.table_h + half[2] + 0.001])
            a = self.obj_adr[name]
            self.data.qpos[a : a + 3] = p
            yaw = float(rng.uniform(-0.4, 0.4))
            self.data.qpos[a + 3 : a + 7] = [math.cos(yaw / 2), 0, 0, math.sin(yaw / 2)]
            pos[name] = p
        return pos

    # ------------------------------------------------------------------- clip
    def clip(self, index: int) -> SegmentData:
        cfg = self.cfg
        scene_id = index // max(cfg.clips_per_scene, 1)
        if scene_id != self._scene_id:
            self._build(scene_id)
        rng = np.random.default_rng(np.random.SeedSequence([self.seed, index, 12]))
        self._reset_robot()
        pos = self._place_objects(rng)
        m, d = self.model, self.data
        name, kind, colour, half = self.objects[int(rng.integers(len(self.objects)))]
        p_obj = pos[name]
        side = (
            "left"
            if p_obj[1] > 0.02
            else "right"
            if p_obj[1] < -0.02
            else ("left", "right")[int(rng.integers(2))]
        )
        k_side = 0 if side == "left" else 1
        place = np.array(
            [
                self.table_x + rng.uniform(0.1, 0.22),
                p_obj[1]
                + (0.12 if side == "left" else -0.12)
                * rng.uniform(0.5, 1.2)
                * (1 if rng.random() < 0.6 else -1),
                p_obj[2],
            ]
        )
        lift = float(rng.uniform(0.08, 0.18))
        top = np.array([0, 0, half[2] + 0.01])
        waypoints = [  # (time fraction, grasp-site target, gripper closed?)
            (0.0, None, False),
            (0.22, p_obj + top + [0, 0, 0.1], False),
            (0.32, p_obj + top, False),
            (0.40, p_obj + top, True),
            (0.52, p_obj + top + [0, 0, lift], True),
            (0.70, place + top + [0, 0, lift], True),
            (0.80, place + top, True),
            (0.86, place + top, False),
            (1.0, None, False),
        ]
        n = max(2, int(round(cfg.clip_seconds * cfg.fps)))
        ik = self.ik[side]
        sl = slice(7 * k_side, 7 * k_side + 7)
        nominal = d.qpos[self.arm_adr[sl]].copy()
        mujoco.mj_kinematics(m, d)
        site = m.site(f"{side}_grasp").id
        start = d.site_xpos[site].copy()
        waypoints[0] = (0.0, start, False)
        waypoints[-1] = (1.0, place + top + [-0.05, 0, 0.15], False)
        frames = np.empty((n, cfg.size, cfg.size, 3), dtype=np.uint8)
        arms = np.empty((n, 14), dtype=np.float32)
        grips = np.empty((n, 2), dtype=np.float32)
        attached: np.ndarray | None = None
        reach_err: float | None = None
        a_obj = self.obj_adr[name]
        renderer = self._renderer
        assert renderer is not None
        for i in range(n):
            u = i / (n - 1)
            j = max(k for k, w in enumerate(waypoints) if w[0] <= u + 1e-9)
            j = min(j, len(waypoints) - 2)
            (u0, p0, _), (u1, p1, g1) = waypoints[j], waypoints[j + 1]
            s = _smooth((u - u0) / max(u1 - u0, 1e-9))
            target = np.asarray(p0) + s * (np.asarray(p1) - np.asarray(p0))
            closed = waypoints[j][2] if s < 1.0 else g1
            ik_err = ik.solve(d, target, nominal=nominal, iters=4)
            if j == 2 and s >= 1.0 - 1e-9 or (j == 3 and reach_err is None):
                reach_err = ik_err
            g = self.grip_closed[k_side] if closed else self.grip_open[k_side]
            d.qpos[self.grip_adr[k_side]] = g
            if self.mirror_adr[k_side] >= 0:
                d.qpos[self.mirror_adr[k_side]] = g
            mujoco.mj_kinematics(m, d)
            if closed and attached is None:
                attached = d.qpos[a_obj : a_obj + 3] - d.site_xpos[site]
            if not closed:
                attached = None
            if attached is not None:
                d.qpos[a_obj : a_obj + 3] = d.site_xpos[site] + attached
                mujoco.mj_kinematics(m, d)
            mujoco.mj_camlight(m, d)
            renderer.update_scene(d, camera=self.robot.head_camera.name)
            frames[i] = renderer.render()
            arms[i] = d.qpos[self.arm_adr]
            grips[i] = d.qpos[self.grip_adr]
        where = "left" if place[1] > p_obj[1] else "right"
        instruction = (
            f"pick up the {colour} {OBJECT_WORDS[kind]} with the {side} hand and place it to the {where}"
        )
        intr = self.robot.head_camera.intrinsics(cfg.size, cfg.size)
        return SegmentData(
            frames=frames,
            timestamps=np.arange(n) / cfg.fps,
            attrs={
                "source_kind": "synthetic",
                "generator": GENERATOR,
                "generator_version": GENERATOR_VERSION,
                "seed": self.seed,
                "index": int(index),
                "robot": self.robot.name,
                "primitive": P.MANIPULATE,
                "instruction": instruction,
                "arm": side,
                "reach_error_m": float(reach_err if reach_err is not None else np.nan),
                "intrinsics": [float(intr[0, 0]), float(intr[1, 1]), float(intr[0, 2]), float(intr[1, 2])],
                "fps": cfg.fps,
            },
            per_frame={"arm_joints": arms, "gripper": grips},
        )

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
