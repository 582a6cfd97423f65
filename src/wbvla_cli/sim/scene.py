"""Scenes: a robot on a floor with placeable props, compiled into one MuJoCo model.

Wheels (cart, trolley) are fixed low-friction spheres with a higher contact priority than the floor, so
their friction (0.02) is the one used: MuJoCo otherwise takes the larger of the two geoms' frictions.

Props are primitive geoms (fast to simulate and to render on a CPU). Movable props have a free joint;
the table is static. Collision bits: the robot's geoms use contype 2 / conaffinity 1 (they touch the
world and props, never each other), the floor and props contype 1 / conaffinity 3.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import mujoco
import numpy as np

from wbvla_cli.errors import ConfigError
from wbvla_cli.robots.model import compile_spec, robot_mjspec
from wbvla_cli.robots.spec import RobotSpec

PROP_KINDS = ("table", "box", "paper_bag", "carton", "basket", "cart", "trolley")


@dataclass(frozen=True)
class Prop:
    """A prop placed at ``pos`` (x, y on the floor) with heading ``yaw`` (rad).

    ``size`` overrides the kind's default half-extents (x, y, z); ``mass`` its mass (kg);
    ``rgba`` its colour; ``z`` lifts it (onto a table, say).
    """

    kind: str
    pos: tuple[float, float] = (1.0, 0.0)
    yaw: float = 0.0
    z: float = 0.0  # height of the prop's bottom (e.g. a table top)
    name: str | None = None
    size: tuple[float, float, float] | None = None
    mass: float | None = None
    rgba: tuple[float, float, float, float] | None = None


_DEFAULTS: dict[
    str, tuple[tuple[float, float, float], float, tuple[float, ...]]
] = {  # half extents (m), mass (kg), rgba
    "table": ((0.35, 0.6, 0.375), 30.0, (0.55, 0.38, 0.22, 1)),
    "box": ((0.15, 0.2, 0.12), 2.0, (0.75, 0.6, 0.4, 1)),
    "paper_bag": ((0.08, 0.16, 0.14), 0.5, (0.82, 0.7, 0.5, 1)),
    "carton": ((0.22, 0.28, 0.18), 3.0, (0.6, 0.45, 0.3, 1)),
    "basket": ((0.18, 0.25, 0.1), 1.0, (0.3, 0.5, 0.75, 1)),
    "cart": ((0.35, 0.5, 0.3), 50.0, (0.35, 0.35, 0.4, 1)),
    "trolley": ((0.3, 0.4, 0.25), 15.0, (0.3, 0.45, 0.4, 1)),  # deck top at 2 z
}


@dataclass(frozen=True)
class SceneSpec:
    props: tuple[Prop, ...] = ()
    floor_rgba: tuple[float, float, float, float] = (0.42, 0.44, 0.47, 1.0)
    shadows: bool = False  # software EGL renders about 10x slower with shadow maps
    lights: int = 2
    # actuator command history (MuJoCo's native actuator delay): samples kept per actuator, 0 for none.
    # With n samples an env's action lag can be set up to n - 2 physics steps (BatchedSim.set_action_lag).
    action_history: int = 0


def _quat_yaw(yaw: float) -> list[float]:
    return [math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)]


def _box(body: mujoco.MjsBody, name: str, half: Sequence[float], pos: Sequence[float], rgba, **kw) -> None:
    body.add_geom(
        name=name,
        type=mujoco.mjtGeom.mjGEOM_BOX,
        size=list(half),
        pos=list(pos),
        rgba=list(rgba),
        contype=1,
        conaffinity=3,
        **kw,
    )


def add_prop(world: mujoco.MjsBody, prop: Prop, index: int) -> str:
    if prop.kind not in _DEFAULTS:
        from wbvla_cli.config import suggest

        raise ConfigError(
            f"unknown prop '{prop.kind}'{suggest(prop.kind, PROP_KINDS)}; props: {', '.join(PROP_KINDS)}"
        )
    half, mass, rgba = _DEFAULTS[prop.kind]
    hx, hy, hz = prop.size or half
    mass = prop.mass if prop.mass is not None else mass
    rgba = prop.rgba or rgba
    name = prop.name or f"{prop.kind}_{index}"
    x, y = prop.pos
    if prop.kind == "table":  # static: top plus four legs
        b = world.add_body(name=name, pos=[x, y, 0.0], quat=_quat_yaw(prop.yaw))
        top = 0.025
        _box(b, f"{name}_top", (hx, hy, top), (0, 0, 2 * hz - top), rgba)
        for i, (sx, sy) in enumerate(((1, 1), (1, -1), (-1, 1), (-1, -1))):
            _box(
                b,
                f"{name}_leg{i}",
                (0.025, 0.025, hz - top),
                (sx * (hx - 0.04), sy * (hy - 0.04), hz - top),
                rgba,
            )
        return name
    if prop.kind == "cart":  # free: platform, handle, low-friction wheels
        wheel = 0.05
        b = world.add_body(name=name, pos=[x, y, wheel], quat=_quat_yaw(prop.yaw))
        b.add_freejoint(name=f"{name}_free")
        deck = 0.03
        _box(b, f"{name}_deck", (hx, hy, deck), (0, 0, wheel + deck), rgba, mass=mass * 0.9)
        handle_h = 2 * hz + 0.6
        for sy in (1, -1):
            _box(
                b,
                f"{name}_post{sy}",
                (0.015, 0.015, handle_h / 2),
                (-hx, sy * (hy - 0.05), wheel + handle_h / 2),
                rgba,
                mass=mass * 0.02,
            )
        b.add_geom(
            name=f"{name}_handle",
            type=mujoco.mjtGeom.mjGEOM_CAPSULE,
            size=[0.018, 0, 0],
            fromto=[-hx, -(hy - 0.05), wheel + handle_h, -hx, hy - 0.05, wheel + handle_h],
            rgba=[0.1, 0.1, 0.1, 1],
            contype=1,
            conaffinity=3,
            mass=mass * 0.02,
        )
        for i, (sx, sy) in enumerate(((1, 1), (1, -1), (-1, 1), (-1, -1))):
            b.add_geom(
                name=f"{name}_wheel{i}",
                type=mujoco.mjtGeom.mjGEOM_SPHERE,
                size=[wheel, 0, 0],
                pos=[sx * (hx - 0.05), sy * (hy - 0.05), 0],
                friction=[0.02, 0.001, 0.001],
                priority=1,
                rgba=[0.05, 0.05, 0.05, 1],
                contype=1,
                conaffinity=3,
                mass=mass * 0.015,
            )
        b.add_site(name=f"{name}_grasp", pos=[-hx, 0, wheel + handle_h], size=[0.02, 0, 0], group=5)
        return name
    if prop.kind == "trolley":  # free: a raised deck on four posts and low-friction wheels
        wheel = 0.04
        b = world.add_body(name=name, pos=[x, y, wheel], quat=_quat_yaw(prop.yaw))
        b.add_freejoint(name=f"{name}_free")
        deck = 0.02
        top = 2 * hz - wheel  # deck top in the body frame: 2 hz above the floor
        _box(b, f"{name}_deck", (hx, hy, deck), (0, 0, top - deck), rgba, mass=mass * 0.7)
        for i, (sx, sy) in enumerate(((1, 1), (1, -1), (-1, 1), (-1, -1))):
            px, py = sx * (hx - 0.03), sy * (hy - 0.03)
            _box(b, f"{name}_post{i}", (0.015, 0.015, top / 2), (px, py, top / 2), rgba, mass=mass * 0.05)
            b.add_geom(name=f"{name}_wheel{i}", type=mujoco.mjtGeom.mjGEOM_SPHERE, size=[wheel, 0, 0],
                       pos=[px, py, 0], friction=[0.02, 0.001, 0.001], priority=1, rgba=[0.05, 0.05, 0.05, 1],
                       contype=1, conaffinity=3, mass=mass * 0.025)  # fmt: skip
        b.add_site(name=f"{name}_grasp", pos=[0, 0, top], size=[0.02, 0, 0], group=5)
        return name
    # free boxes: box, paper_bag (with handles), carton and basket (open tops)
    b = world.add_body(name=name, pos=[x, y, prop.z + hz + 0.001], quat=_quat_yaw(prop.yaw))
    b.add_freejoint(name=f"{name}_free")
    if prop.kind in ("box", "paper_bag"):
        _box(b, f"{name}_body", (hx, hy, hz), (0, 0, 0), rgba, mass=mass)
        if prop.kind == "paper_bag":
            b.add_geom(
                name=f"{name}_handle",
                type=mujoco.mjtGeom.mjGEOM_CAPSULE,
                size=[0.006, 0, 0],
                fromto=[0, -hy * 0.5, hz + 0.04, 0, hy * 0.5, hz + 0.04],
                rgba=[0.6, 0.45, 0.3, 1],
                contype=1,
                conaffinity=3,
                mass=0.01,
            )
    else:  # open container: floor and four walls
        t = 0.01
        _box(b, f"{name}_floor", (hx, hy, t), (0, 0, -hz + t), rgba, mass=mass * 0.4)
        for i, (wx, wy, px, py) in enumerate(
            ((t, hy, hx - t, 0), (t, hy, -hx + t, 0), (hx, t, 0, hy - t), (hx, t, 0, -hy + t))
        ):
            _box(b, f"{name}_wall{i}", (wx, wy, hz), (px, py, 0), rgba, mass=mass * 0.15)
    b.add_site(name=f"{name}_grasp", pos=[0, 0, hz], size=[0.02, 0, 0], group=5)
    return name


def scene_mjspec(robot: RobotSpec, scene: SceneSpec | None = None) -> mujoco.MjSpec:
    scene = scene or SceneSpec()
    ms = robot_mjspec(robot)
    vis = ms.visual
    vis.quality.shadowsize = 2048 if scene.shadows else 0
    vis.headlight.ambient = [0.35, 0.35, 0.35]
    vis.headlight.diffuse = [0.5, 0.5, 0.5]
    vis.global_.offwidth = max(vis.global_.offwidth, 640)
    vis.global_.offheight = max(vis.global_.offheight, 480)
    tex = ms.add_texture(
        name="wbvla_floor_tex",
        type=mujoco.mjtTexture.mjTEXTURE_2D,
        builtin=mujoco.mjtBuiltin.mjBUILTIN_CHECKER,
        width=256,
        height=256,
        rgb1=list(scene.floor_rgba[:3]),
        rgb2=[c * 0.8 for c in scene.floor_rgba[:3]],
    )
    mat = ms.add_material(name="wbvla_floor_mat", texrepeat=[8, 8], texuniform=True)
    mat.textures[mujoco.mjtTextureRole.mjTEXROLE_RGB] = tex.name
    ms.add_texture(
        name="wbvla_sky",
        type=mujoco.mjtTexture.mjTEXTURE_SKYBOX,
        builtin=mujoco.mjtBuiltin.mjBUILTIN_GRADIENT,
        width=64,
        height=64,
        rgb1=[0.75, 0.8, 0.88],
        rgb2=[0.35, 0.4, 0.5],
    )
    world = ms.worldbody
    world.add_geom(
        name="floor",
        type=mujoco.mjtGeom.mjGEOM_PLANE,
        size=[0, 0, 0.05],
        material="wbvla_floor_mat",
        contype=1,
        conaffinity=3,
        condim=3,
        friction=[1.0, 0.005, 0.0001],
    )
    for i in range(scene.lights):
        ang = 2 * math.pi * i / max(scene.lights, 1)
        world.add_light(
            name=f"wbvla_light{i}",
            pos=[3 * math.cos(ang), 3 * math.sin(ang), 4.0],
            dir=[-math.cos(ang), -math.sin(ang), -1.3],
            castshadow=scene.shadows,
            diffuse=[0.45, 0.45, 0.45],
        )
    for i, prop in enumerate(scene.props):
        add_prop(world, prop, i)
    if scene.action_history > 0:
        for act in ms.actuators:
            act.nsample = int(scene.action_history)
            act.interp = 0  # zero-order hold: a lag of k steps replays the command of k steps ago
            act.delay = 0.0
    return ms


@dataclass
class Scene:
    """A compiled scene and the index maps the simulator reads with.

    Arrays index MuJoCo's vectors in ``robot.actuated_joints`` order: ``qpos_adr`` (J,), ``dof_adr`` (J,),
    and actuator ``i`` drives joint ``i``.
    """

    robot: RobotSpec
    spec: SceneSpec
    model: mujoco.MjModel
    qpos_adr: np.ndarray = field(init=False)
    dof_adr: np.ndarray = field(init=False)
    base_qpos_adr: int = field(init=False)
    base_dof_adr: int = field(init=False)
    pelvis_id: int = field(init=False)
    torso_id: int = field(init=False)
    foot_ids: np.ndarray = field(init=False)
    foot_sensor_adr: np.ndarray = field(init=False)
    imu_site_id: int = field(init=False)
    camera_id: int = field(init=False)

    def __post_init__(self) -> None:
        m = self.model
        self.qpos_adr = np.array(
            [m.jnt_qposadr[m.joint(j).id] for j in self.robot.actuated_joints], dtype=np.int64
        )
        self.dof_adr = np.array(
            [m.jnt_dofadr[m.joint(j).id] for j in self.robot.actuated_joints], dtype=np.int64
        )
        self.pelvis_id = m.body(self.robot.pelvis).id
        free = [
            j
            for j in range(m.njnt)
            if m.jnt_type[j] == mujoco.mjtJoint.mjJNT_FREE and m.jnt_bodyid[j] == self.pelvis_id
        ]
        if not free:
            raise ConfigError(f"robot '{self.robot.name}': the pelvis body has no free joint")
        self.base_qpos_adr = int(m.jnt_qposadr[free[0]])
        self.base_dof_adr = int(m.jnt_dofadr[free[0]])
        self.torso_id = m.body(self.robot.torso).id
        self.foot_ids = np.array([m.body(f).id for f in self.robot.feet])
        self.foot_sensor_adr = np.array(
            [m.sensor_adr[m.sensor(f"wbvla_{s}_foot_contact").id] for s in ("left", "right")]
        )
        self.imu_site_id = m.site(self.robot.imu_site).id
        self.camera_id = m.camera(self.robot.head_camera.name).id

    @property
    def num_joints(self) -> int:
        return len(self.robot.actuated_joints)


def build_scene(robot: RobotSpec, scene: SceneSpec | None = None) -> Scene:
    scene = scene or SceneSpec()
    ms = scene_mjspec(robot, scene)
    model = compile_spec(ms, f"scene for robot '{robot.name}'")
    return Scene(robot=robot, spec=scene, model=model)
