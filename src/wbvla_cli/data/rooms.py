"""Randomised rooms for synthetic egocentric video: walls, floor, lighting and manipulable props.

Everything is a primitive geom, so that software rendering stays fast on a CPU (docs/data.md). A room
is drawn from a seed: its size, wall and floor textures (MuJoCo's builtin checker, gradient and random
dot textures give optical flow something to track, like real rooms), lights, and props placed around
the walls. The camera rig is a mocap body: generators move it by setting ``mocap_pos``/``mocap_quat``
and calling ``mj_kinematics`` (no physics is stepped).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import mujoco
import numpy as np

from wbvla_cli.sim.scene import Prop, add_prop

GOAL_KINDS = ("box", "paper_bag", "basket", "carton")
PARK_Z = -10.0  # where unused mocap bodies wait, below the floor
GOAL_TABLE_MAX = 1.0  # the goal table's leg length: any top height up to this shows


def _rgb(rng: np.random.Generator, lo: float = 0.15, hi: float = 0.9) -> list[float]:
    return [float(x) for x in rng.uniform(lo, hi, 3)]


def _rgba(rng: np.random.Generator, lo: float = 0.15, hi: float = 0.9) -> tuple[float, float, float, float]:
    r, g, b = _rgb(rng, lo, hi)
    return (r, g, b, 1.0)


@dataclass
class Room:
    """A compiled room: the model, the rig's mocap index and camera, and where the props are."""

    model: mujoco.MjModel
    rig_mocap: int
    camera: str
    fovy_deg: float
    half_extent: tuple[float, float]  # room half-size (x, y), m
    goal_half: dict[str, tuple[float, float, float]] = field(default_factory=dict)

    def mocap(self, body: str) -> int:
        return int(self.model.body_mocapid[self.model.body(body).id])

    def place_goal(
        self, data: mujoco.MjData, kind: str, x: float, y: float, yaw: float, table_height: float
    ) -> None:
        """Show the ``kind`` goal prop at (x, y), on the goal table when ``table_height > 0``."""
        quat = [math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)]
        for k in GOAL_KINDS:
            data.mocap_pos[self.mocap(f"goal_{k}")] = [0.0, 0.0, PARK_Z]
        t = self.mocap("goal_table")
        if table_height > 0:
            data.mocap_pos[t] = [x, y, min(table_height, GOAL_TABLE_MAX)]
            data.mocap_quat[t] = quat
        else:
            data.mocap_pos[t] = [0.0, 0.0, PARK_Z]
        g = self.mocap(f"goal_{kind}")
        data.mocap_pos[g] = [x, y, max(table_height, 0.0)]
        data.mocap_quat[g] = quat


def _texture(ms: mujoco.MjSpec, name: str, rng: np.random.Generator, kind: str) -> str:
    t = ms.add_texture(name=name, type=mujoco.mjtTexture.mjTEXTURE_2D, width=64, height=64)
    c1 = _rgb(rng)
    c2 = [min(1.0, max(0.0, c + float(rng.uniform(-0.35, 0.35)))) for c in c1]
    t.rgb1, t.rgb2 = c1, c2
    if kind == "checker":
        t.builtin = mujoco.mjtBuiltin.mjBUILTIN_CHECKER
    elif kind == "gradient":
        t.builtin = mujoco.mjtBuiltin.mjBUILTIN_GRADIENT
    else:
        t.builtin = mujoco.mjtBuiltin.mjBUILTIN_FLAT
    # random dots on every texture: the texture real walls and floors have
    t.mark = mujoco.mjtMark.mjMARK_RANDOM
    t.random = float(rng.uniform(0.04, 0.12))
    bright = float(np.mean(c1)) < 0.5
    t.markrgb = [min(1.0, c + 0.45) if bright else c * 0.25 for c in c1]
    return name


def _material(ms: mujoco.MjSpec, name: str, tex: str, repeat: float) -> str:
    m = ms.add_material(name=name, texrepeat=[repeat, repeat], texuniform=True)
    m.textures[mujoco.mjtTextureRole.mjTEXROLE_RGB] = tex
    return name


def _shelf(
    world: mujoco.MjsBody, name: str, x: float, y: float, yaw: float, rng: np.random.Generator
) -> None:
    """A static open shelf: two uprights and three or four planks."""
    hx, hy, h = 0.2, float(rng.uniform(0.4, 0.7)), float(rng.uniform(1.2, 1.8))
    rgba = [*_rgb(rng, 0.3, 0.8), 1.0]
    b = world.add_body(name=name, pos=[x, y, 0.0], quat=[math.cos(yaw / 2), 0, 0, math.sin(yaw / 2)])
    for sy in (1, -1):
        b.add_geom(
            type=mujoco.mjtGeom.mjGEOM_BOX, size=[hx, 0.015, h / 2], pos=[0, sy * hy, h / 2], rgba=rgba
        )
    n = int(rng.integers(3, 5))
    for i in range(n):
        z = 0.05 + i * (h - 0.1) / (n - 1)
        b.add_geom(type=mujoco.mjtGeom.mjGEOM_BOX, size=[hx, hy, 0.012], pos=[0, 0, z], rgba=rgba)
        if rng.random() < 0.7 and i < n - 1:  # something on the plank
            bs = rng.uniform(0.04, 0.1, 3)
            b.add_geom(
                type=mujoco.mjtGeom.mjGEOM_BOX,
                size=[float(bs[0]), float(bs[1]), float(bs[2])],
                pos=[0.0, float(rng.uniform(-hy + 0.1, hy - 0.1)), z + 0.012 + float(bs[2])],
                rgba=[*_rgb(rng), 1.0],
            )


def build_room(
    seed: int,
    size: int = 128,
    fovy_range: tuple[float, float] = (45.0, 65.0),
    extra_props: int | None = None,
) -> Room:
    """A random room around the origin, with a mocap camera rig and mocap goal bodies (see
    :meth:`Room.place_goal`), and furniture along the walls."""
    rng = np.random.default_rng(seed)
    ms = mujoco.MjSpec()
    ms.option.timestep = 0.01
    vis = ms.visual
    vis.quality.shadowsize = 0
    amb = float(rng.uniform(0.3, 0.55))
    vis.headlight.ambient = [amb, amb, amb]
    vis.headlight.diffuse = [float(rng.uniform(0.2, 0.5))] * 3
    vis.global_.offwidth = max(size, 64)
    vis.global_.offheight = max(size, 64)
    vis.map.znear = 0.01
    hx, hy, wall_h = float(rng.uniform(2.5, 4.5)), float(rng.uniform(2.5, 4.5)), float(rng.uniform(2.6, 3.2))
    world = ms.worldbody
    kinds = ("checker", "gradient", "flat")
    floor_tex = _texture(ms, "floor_tex", rng, kinds[int(rng.integers(3))])
    world.add_geom(
        name="floor",
        type=mujoco.mjtGeom.mjGEOM_PLANE,
        size=[hx, hy, 0.05],
        material=_material(ms, "floor_mat", floor_tex, float(rng.uniform(0.3, 1.0))),
    )
    wall_tex = _texture(ms, "wall_tex", rng, kinds[int(rng.integers(3))])
    wall_mat = _material(ms, "wall_mat", wall_tex, float(rng.uniform(0.3, 1.0)))
    t = 0.05
    for i, (px, py, nx, ny, half_w) in enumerate(
        ((hx, 0, -1, 0, hy), (-hx, 0, 1, 0, hy), (0, hy, 0, -1, hx), (0, -hy, 0, 1, hx))
    ):  # planes facing into the room (2D textures map cleanly onto planes)
        z_ax = np.array([nx, ny, 0.0])
        x_ax = np.array([0.0, 0.0, 1.0])
        rot = np.stack([x_ax, np.cross(z_ax, x_ax), z_ax], axis=1)
        quat = np.zeros(4)
        mujoco.mju_mat2Quat(quat, rot.flatten())
        world.add_geom(
            name=f"wall{i}",
            type=mujoco.mjtGeom.mjGEOM_PLANE,
            size=[wall_h / 2, half_w, 0.05],
            pos=[px, py, wall_h / 2],
            quat=[float(q) for q in quat],
            material=wall_mat,
        )
    # posters, doors and windows: flat boxes on the walls (corners for the feature tracker)
    for i in range(int(rng.integers(6, 14))):
        side = int(rng.integers(4))
        w, h = float(rng.uniform(0.3, 1.2)), float(rng.uniform(0.3, 1.6))
        z = float(rng.uniform(h / 2 + 0.2, wall_h - h / 2 - 0.1))
        if side < 2:
            u = float(rng.uniform(-hy + w, hy - w))
            pos, half = [(hx - 0.01) * (1 if side == 0 else -1), u, z], [0.01, w / 2, h / 2]
        else:
            u = float(rng.uniform(-hx + w, hx - w))
            pos, half = [u, (hy - 0.01) * (1 if side == 2 else -1), z], [w / 2, 0.01, h / 2]
        world.add_geom(
            name=f"poster{i}",
            type=mujoco.mjtGeom.mjGEOM_BOX,
            size=half,
            pos=pos,
            rgba=[*_rgb(rng, 0.05, 0.95), 1],
        )
    world.add_geom(
        name="ceiling",
        type=mujoco.mjtGeom.mjGEOM_BOX,
        size=[hx, hy, t],
        pos=[0, 0, wall_h + t],
        rgba=[0.9, 0.9, 0.88, 1],
    )
    for i in range(int(rng.integers(1, 4))):
        world.add_light(
            name=f"light{i}",
            pos=[float(rng.uniform(-hx, hx)), float(rng.uniform(-hy, hy)), wall_h - 0.1],
            dir=[0, 0, -1],
            diffuse=[float(rng.uniform(0.3, 0.7))] * 3,
            castshadow=False,
        )
    idx = 0
    # the goal of a clip: a table and one manipulable prop per kind, all mocap bodies that a generator
    # moves per clip (a table sunk into the floor shows a lower top; unused bodies are parked below it)
    thx, thy = float(rng.uniform(0.3, 0.45)), float(rng.uniform(0.4, 0.8))
    table = world.add_body(name="goal_table", mocap=True, pos=[0, 0, PARK_Z])
    trgba = [*_rgb(rng, 0.3, 0.8), 1.0]
    top = 0.025
    table.add_geom(type=mujoco.mjtGeom.mjGEOM_BOX, size=[thx, thy, top], pos=[0, 0, -top], rgba=trgba)
    for sx, sy in ((1, 1), (1, -1), (-1, 1), (-1, -1)):
        table.add_geom(
            type=mujoco.mjtGeom.mjGEOM_BOX,
            size=[0.025, 0.025, GOAL_TABLE_MAX / 2],
            pos=[sx * (thx - 0.04), sy * (thy - 0.04), -GOAL_TABLE_MAX / 2],
            rgba=trgba,
        )
    goal_half: dict[str, tuple[float, float, float]] = {}
    for kind in GOAL_KINDS:
        gx, gy, gz = (float(x) for x in rng.uniform(0.06, 0.2, 3))
        goal_half[kind] = half_g = (gx, gy, gz)
        body = world.add_body(name=f"goal_{kind}", mocap=True, pos=[0, 0, PARK_Z])
        body.add_geom(
            type=mujoco.mjtGeom.mjGEOM_BOX, size=list(half_g), pos=[0, 0, half_g[2]], rgba=[*_rgb(rng), 1.0]
        )
        if kind in ("basket", "carton"):  # a rim, so that open containers read as containers
            body.add_geom(
                type=mujoco.mjtGeom.mjGEOM_BOX,
                size=[half_g[0] * 1.05, half_g[1] * 1.05, 0.01],
                pos=[0, 0, 2 * half_g[2]],
                rgba=[*_rgb(rng, 0.05, 0.5), 1.0],
            )
        if kind == "paper_bag":
            body.add_geom(
                type=mujoco.mjtGeom.mjGEOM_CAPSULE,
                size=[0.006, 0, 0],
                fromto=[0, -half_g[1] * 0.5, 2 * half_g[2] + 0.04, 0, half_g[1] * 0.5, 2 * half_g[2] + 0.04],
                rgba=[0.6, 0.45, 0.3, 1],
            )
    # furniture along the walls, facing the room
    n_extra = int(rng.integers(3, 8)) if extra_props is None else extra_props
    for k in range(n_extra):
        side = int(rng.integers(4))
        u = float(rng.uniform(-0.8, 0.8))
        if side == 0:
            x, y, yaw = hx - 0.5, u * hy, math.pi
        elif side == 1:
            x, y, yaw = -hx + 0.5, u * hy, 0.0
        elif side == 2:
            x, y, yaw = u * hx, hy - 0.5, -math.pi / 2
        else:
            x, y, yaw = u * hx, -hy + 0.5, math.pi / 2
        if math.hypot(x, y) < 1.0:
            continue
        r = rng.random()
        if r < 0.3:
            _shelf(world, f"shelf{k}", x, y, yaw, rng)
        elif r < 0.6:
            th = float(rng.uniform(0.5, 0.9))
            add_prop(
                world,
                Prop("table", (x, y), yaw=yaw, size=(0.35, 0.6, th / 2), rgba=_rgba(rng, 0.3, 0.8)),
                idx,
            )
            idx += 1
            add_prop(world, Prop(GOAL_KINDS[int(rng.integers(4))], (x, y), z=th, rgba=_rgba(rng)), idx)
            idx += 1
        elif r < 0.8:
            add_prop(world, Prop("cart", (x, y), yaw=yaw, rgba=_rgba(rng, 0.2, 0.6)), idx)
            idx += 1
        else:
            add_prop(world, Prop(GOAL_KINDS[int(rng.integers(4))], (x, y), yaw=yaw, rgba=_rgba(rng)), idx)
            idx += 1
    fovy = float(rng.uniform(*fovy_range))
    rig = world.add_body(name="rig", mocap=True, pos=[0, 0, 1.5])
    # camera looks along the rig's +x with +z up
    rig.add_camera(name="ego", fovy=fovy, quat=[-0.5, -0.5, 0.5, 0.5])  # xyaxes (0 -1 0) (0 0 1)
    model = ms.compile()
    return Room(
        model=model,
        rig_mocap=int(model.body_mocapid[model.body("rig").id]),
        camera="ego",
        fovy_deg=fovy,
        half_extent=(hx, hy),
        goal_half=goal_half,
    )


def intrinsics(fovy_deg: float, width: int, height: int) -> tuple[float, float, float, float]:
    f = (height / 2.0) / math.tan(math.radians(fovy_deg) / 2.0)
    return (f, f, width / 2.0, height / 2.0)
