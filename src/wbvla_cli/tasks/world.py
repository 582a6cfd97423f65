"""One task episode's MuJoCo world: the robot, the task's props, the grasp welds and the cameras.

Grasping (the same rule for every policy and executor, docs/tasks.md): every graspable object carries one
grasp point per hand that may hold it (a site ``<object>_gp_<hand>``), and every (hand, object) pair has a
weld equality, inactive at first. At each 50 Hz control step a hand whose gripper is commanded closed
(closure >= 0.5) and whose grasp site is within ``grasp_radius`` of one of the object's grasp points for
that hand engages the weld at the current relative pose (so nothing jumps); opening the gripper
(closure < 0.5) releases it. The fingers still collide with the objects, so a hand can push an object
away before it holds it.

State: the arms, waist and grippers are always simulated (PD position actuators). What moves the base and
the legs is the executor's business (:mod:`wbvla_cli.tasks.executors`).
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, field
from typing import Any

os.environ.setdefault("MUJOCO_GL", "egl")

import mujoco  # noqa: E402
import numpy as np  # noqa: E402

from wbvla_cli.contracts import ARM_DOF, GRIPPERS
from wbvla_cli.errors import ConfigError  # noqa: E402
from wbvla_cli.robots.model import compile_spec  # noqa: E402
from wbvla_cli.robots.posture import standing_qpos  # noqa: E402
from wbvla_cli.robots.spec import RobotSpec  # noqa: E402
from wbvla_cli.sim.scene import Prop, Scene, SceneSpec, scene_mjspec  # noqa: E402

HANDS = ("left", "right")
THIRD_PERSON = "third_person"


@dataclass
class Layout:
    """What a task draws for one episode (world frame, metres and radians)."""

    props: list[Prop]
    start: tuple[float, float, float]  # robot pelvis x, y and heading
    # object body name -> {hand: grasp point in the object's frame}
    grasp_points: dict[str, dict[str, tuple[float, float, float]]]
    instruction: str
    max_seconds: float
    info: dict[str, Any] = field(default_factory=dict)  # task-specific numbers the detectors and scripts read
    floor_rgba: tuple[float, float, float, float] = (0.42, 0.44, 0.47, 1.0)


def _lookat_xyaxes(offset: np.ndarray) -> list[float]:
    f = -offset / np.linalg.norm(offset)
    x = np.cross(f, [0.0, 0.0, 1.0])
    x /= np.linalg.norm(x)
    y = np.cross(x, f)
    return [*x.tolist(), *y.tolist()]


def check_robot(robot: RobotSpec) -> None:
    """Refuse a robot the task suite cannot run: it needs two 7-joint arms with grippers and grasp sites."""
    from wbvla_cli.robots.model import robot_mjspec

    sites = {s.name for s in robot_mjspec(robot).sites}
    missing = [f"{h}_grasp" for h in HANDS if f"{h}_grasp" not in sites]
    if len(robot.arms) != ARM_DOF or len(robot.grippers) != GRIPPERS or missing:
        raise ConfigError(
            f"robot '{robot.name}': the task suite needs two 7-joint arms with grippers and sites left_grasp and "
            f"right_grasp (it has {len(robot.arms)} arm joints, {len(robot.grippers)} grippers"
            + (f", no {', '.join(missing)})" if missing else ")")
        )


class TaskWorld:
    """A compiled episode world with one MjData. Joint vectors are in ``robot.actuated_joints`` order."""

    def __init__(self, robot: RobotSpec, layout: Layout, grasp_radius: float = 0.05):
        self.robot, self.layout, self.grasp_radius = robot, layout, float(grasp_radius)
        spec = SceneSpec(props=tuple(layout.props), floor_rgba=layout.floor_rgba)
        ms = scene_mjspec(robot, spec)
        bodies = {b.name: b for b in ms.bodies}
        for obj, points in layout.grasp_points.items():
            if obj not in bodies:
                raise ConfigError(f"task layout: no prop body named '{obj}'")
            for hand, p in points.items():
                bodies[obj].add_site(name=f"{obj}_gp_{hand}", pos=list(p), size=[0.015, 0, 0], group=5)
        hand_body = {}
        for s in ms.sites:
            if s.name in (f"{h}_grasp" for h in HANDS):
                hand_body[s.name.split("_")[0]] = s.parent.name
        if set(hand_body) != set(HANDS):
            raise ConfigError(f"robot '{robot.name}': the task suite needs sites left_grasp and right_grasp")
        self.weld_names: dict[tuple[str, str], str] = {}
        for obj, points in layout.grasp_points.items():
            for hand in points:
                name = f"weld_{hand}_{obj}"
                eq = ms.add_equality(name=name, type=mujoco.mjtEq.mjEQ_WELD, active=False)
                eq.name1, eq.name2 = hand_body[hand], obj
                eq.objtype = mujoco.mjtObj.mjOBJ_BODY
                eq.solref = [0.01, 1.0]
                self.weld_names[(hand, obj)] = name
        pelvis = bodies[robot.pelvis]
        off = np.array([-1.9, -1.7, 0.8])
        cam = pelvis.add_camera(
            name=THIRD_PERSON, pos=off.tolist(), mode=mujoco.mjtCamLight.mjCAMLIGHT_TRACKCOM
        )
        cam.alt.type = mujoco.mjtOrientation.mjORIENTATION_XYAXES
        cam.alt.xyaxes = _lookat_xyaxes(off)
        cam.fovy = 50.0
        ms.visual.global_.offwidth = max(ms.visual.global_.offwidth, 640)
        ms.visual.global_.offheight = max(ms.visual.global_.offheight, 480)
        self.model = compile_spec(ms, f"task scene for robot '{robot.name}'")
        self.scene = Scene(robot=robot, spec=spec, model=self.model)
        m = self.model
        self.data = mujoco.MjData(m)
        self.dt = float(m.opt.timestep)
        self.hand_site = {h: m.site(f"{h}_grasp").id for h in HANDS}
        self.hand_body = {h: m.body(hand_body[h]).id for h in HANDS}
        self.obj_body = {o: m.body(o).id for o in layout.grasp_points}
        self.gp_site = {
            (o, h): m.site(f"{o}_gp_{h}").id for o, pts in layout.grasp_points.items() for h in pts
        }
        self.weld_id = {k: m.equality(v).id for k, v in self.weld_names.items()}
        self.arms = robot.group_slice("arms")
        self.grippers = robot.group_slice("grippers") if robot.grippers else slice(0, 0)
        rng = np.array([m.jnt_range[m.joint(j).id] for j in robot.actuated_joints])
        self.q_lower, self.q_upper = rng[:, 0], rng[:, 1]
        self.grip_open = self.q_upper[self.grippers].copy()
        self.grip_closed = self.q_lower[self.grippers].copy()
        self.default = robot.default_vector()
        self.targets = self.default.copy()  # PD targets, actuated order
        self.closure = np.zeros(2)
        self._renderers: dict[tuple[int, int], mujoco.Renderer] = {}
        self.reset()

    # ----------------------------------------------------------------- state
    def reset(self) -> None:
        m, d = self.model, self.data
        mujoco.mj_resetData(m, d)
        q = standing_qpos(self.scene)  # the props at their layout poses, the robot standing at the origin
        b = self.scene.base_qpos_adr
        self.h_nom = float(q[b + 2])
        x, y, yaw = self.layout.start
        q[b : b + 2] = [x, y]
        q[b + 3 : b + 7] = [math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)]
        d.qpos[:] = q
        self._set_gripper_joints_open(d)
        self.targets = self.default.copy()
        self.targets[self.grippers] = self.grip_open
        d.ctrl[:] = self.targets
        for eid in self.weld_id.values():
            d.eq_active[eid] = 0
        self.closure[:] = 0.0
        mujoco.mj_forward(m, d)

    def _set_gripper_joints_open(self, d: mujoco.MjData) -> None:
        m = self.model
        for k, j in enumerate(self.robot.grippers):
            d.qpos[m.jnt_qposadr[m.joint(j).id]] = self.grip_open[k]
            mirror = f"{j}_mirror"
            if mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, mirror) >= 0:
                d.qpos[m.jnt_qposadr[m.joint(mirror).id]] = self.grip_open[k]

    @property
    def time(self) -> float:
        """Simulated seconds since reset (MuJoCo's clock)."""
        return float(self.data.time)

    @property
    def joint_pos(self) -> np.ndarray:
        return self.data.qpos[self.scene.qpos_adr].copy()

    @property
    def joint_vel(self) -> np.ndarray:
        return self.data.qvel[self.scene.dof_adr].copy()

    @property
    def base_pos(self) -> np.ndarray:
        b = self.scene.base_qpos_adr
        return self.data.qpos[b : b + 3].copy()

    @property
    def base_quat(self) -> np.ndarray:
        b = self.scene.base_qpos_adr
        return self.data.qpos[b + 3 : b + 7].copy()

    @property
    def base_yaw(self) -> float:
        w, x, y, z = self.base_quat
        return math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))

    @property
    def odometry(self) -> np.ndarray:
        """(3,) x, y (m) and yaw (rad) of the base in the world: what a robot's state estimator reports."""
        p = self.base_pos
        return np.array([p[0], p[1], self.base_yaw])

    @property
    def base_rot(self) -> np.ndarray:
        return self.data.xmat[self.scene.pelvis_id].reshape(3, 3).copy()

    @property
    def base_ang_vel(self) -> np.ndarray:
        d = self.scene.base_dof_adr
        return self.data.qvel[d + 3 : d + 6].copy()

    @property
    def projected_gravity(self) -> np.ndarray:
        return -self.base_rot[2, :]

    def hand_pos(self, hand: str) -> np.ndarray:
        return self.data.site_xpos[self.hand_site[hand]].copy()

    def grasp_point(self, obj: str, hand: str) -> np.ndarray:
        return self.data.site_xpos[self.gp_site[(obj, hand)]].copy()

    def body_pos(self, name: str) -> np.ndarray:
        return self.data.xpos[self.model.body(name).id].copy()

    def body_yaw(self, name: str) -> float:
        mat = self.data.xmat[self.model.body(name).id].reshape(3, 3)
        return math.atan2(mat[1, 0], mat[0, 0])

    def body_vel(self, name: str) -> np.ndarray:
        """Linear velocity (world) of a free body's origin."""
        bid = self.model.body(name).id
        adr = self.model.jnt_dofadr[self.model.body_jntadr[bid]]
        return self.data.qvel[adr : adr + 3].copy()

    def held_by(self, obj: str) -> set[str]:
        return {h for (h, o), eid in self.weld_id.items() if o == obj and self.data.eq_active[eid]}

    def to_base(self, p_world: np.ndarray) -> np.ndarray:
        """A world point in the pelvis's heading frame (x ahead, y left, z up; origin at the pelvis)."""
        c, s = math.cos(self.base_yaw), math.sin(self.base_yaw)
        dx = np.asarray(p_world) - self.base_pos
        return np.array([c * dx[0] + s * dx[1], -s * dx[0] + c * dx[1], dx[2]])

    # --------------------------------------------------------------- commands
    def set_upper_body(self, arm_targets: np.ndarray, closure: np.ndarray) -> None:
        """Arm joint targets (14) and gripper closures (2, 0 open .. 1 closed) for the next control step."""
        self.targets[self.arms] = np.clip(arm_targets, self.q_lower[self.arms], self.q_upper[self.arms])
        self.closure[:] = np.clip(closure, 0.0, 1.0)
        self.targets[self.grippers] = self.grip_open + self.closure * (self.grip_closed - self.grip_open)

    def update_grasps(self) -> None:
        """The weld rule of the module docstring, once per control step."""
        m, d = self.model, self.data
        for (hand, obj), eid in self.weld_id.items():
            k = HANDS.index(hand)
            closed = self.closure[k] >= 0.5
            if d.eq_active[eid] and not closed:
                d.eq_active[eid] = 0
            elif not d.eq_active[eid] and closed:
                if np.linalg.norm(self.hand_pos(hand) - self.grasp_point(obj, hand)) <= self.grasp_radius:
                    b1, b2 = self.hand_body[hand], self.obj_body[obj]
                    r1 = d.xmat[b1].reshape(3, 3)
                    qinv, rel = np.zeros(4), np.zeros(4)
                    mujoco.mju_negQuat(qinv, d.xquat[b1])
                    mujoco.mju_mulQuat(rel, qinv, d.xquat[b2])
                    m.eq_data[eid, 0:3] = 0.0
                    m.eq_data[eid, 3:6] = r1.T @ (d.xpos[b2] - d.xpos[b1])
                    m.eq_data[eid, 6:10] = rel
                    m.eq_data[eid, 10] = 1.0
                    d.eq_active[eid] = 1

    def physics_step(self) -> None:
        self.data.ctrl[:] = self.targets
        mujoco.mj_step(self.model, self.data)

    def finite(self) -> bool:
        d = self.data
        return bool(np.isfinite(d.qpos).all() and np.isfinite(d.qvel).all())

    def fallen(self) -> bool:
        """Tilt beyond 60 degrees or the pelvis below half its standing height (the LMO env's rule)."""
        return bool(self.projected_gravity[2] > -0.5 or self.base_pos[2] < 0.5 * self.h_nom)

    # --------------------------------------------------------------- cameras
    def render(self, camera: str, width: int, height: int) -> np.ndarray:
        key = (width, height)
        r = self._renderers.get(key)
        if r is None:
            r = mujoco.Renderer(self.model, height=height, width=width)
            self._renderers[key] = r
        mujoco.mj_camlight(self.model, self.data)
        r.update_scene(self.data, camera=camera)
        return r.render().copy()

    def head_frame(self, size: int) -> np.ndarray:
        return self.render(self.robot.head_camera.name, size, size)

    def close(self) -> None:
        for r in self._renderers.values():
            r.close()
        self._renderers.clear()
