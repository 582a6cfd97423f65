"""A user robot: any MJCF plus a small YAML spec naming its groups, gains and bodies.

Example (paths are relative to the spec file)::

    name: my_humanoid
    mjcf: my_humanoid.xml
    groups:
      legs: [l_hip_pitch, l_hip_roll, l_hip_yaw, l_knee, l_ankle_pitch, l_ankle_roll, r_hip_pitch, ...]
      waist: [waist_yaw]
      arms: [...]
      grippers: []
    gains:                      # ordered: the first regex that fully matches a joint wins
      - {match: ".*knee",  kp: 250, kd: 6, torque_limit: 150}
      - {match: ".*",      kp: 100, kd: 3, torque_limit: 60}
    default_pose: {l_knee: 0.5, r_knee: 0.5}
    feet: [l_foot, r_foot]
    pelvis: pelvis
    torso: torso
    imu_site: imu
    head_camera: {name: head_camera, fovy_deg: 42.6}   # or {body: head, pos: [...], xyaxes: [...]}
    locked_joints: []
    collisions: all             # or feet-only
    timestep: 0.005
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from wbvla_cli.errors import RobotError
from wbvla_cli.robots.spec import GROUPS, CameraSpec, RobotSpec, resolve_gains

_KEYS = {
    "name",
    "mjcf",
    "groups",
    "gains",
    "default_pose",
    "feet",
    "pelvis",
    "torso",
    "imu_site",
    "head_camera",
    "locked_joints",
    "collisions",
    "timestep",
    "description",
}


def _str_list(value: Any, where: str) -> tuple[str, ...]:
    if value is None:
        return ()
    if not isinstance(value, list) or not all(isinstance(v, str) for v in value):
        raise RobotError(f"{where} must be a list of names")
    return tuple(value)


def load(path: str | Path) -> RobotSpec:
    from wbvla_cli.config import load_file, suggest
    from wbvla_cli.errors import ConfigError

    p = Path(path)
    try:
        data = load_file(p)
    except ConfigError as e:
        raise RobotError(str(e).replace("config file", "robot spec")) from None
    where = f"robot spec {p}"
    unknown = sorted(set(data) - _KEYS)
    if unknown:
        raise RobotError(f"{where}: unknown key '{unknown[0]}'{suggest(unknown[0], _KEYS)}")
    for key in ("mjcf", "groups", "gains", "feet", "pelvis", "torso", "imu_site"):
        if key not in data:
            raise RobotError(f"{where}: missing key '{key}'")
    groups = data["groups"]
    if not isinstance(groups, dict):
        raise RobotError(f"{where}: groups must map legs/waist/arms/grippers to joint lists")
    bad = sorted(set(groups) - set(GROUPS))
    if bad:
        raise RobotError(f"{where}: unknown group '{bad[0]}'{suggest(bad[0], GROUPS)}")
    g = {k: _str_list(groups.get(k), f"{where}: groups.{k}") for k in GROUPS}
    joints = g["legs"] + g["waist"] + g["arms"] + g["grippers"]
    rules = []
    if not isinstance(data["gains"], list):
        raise RobotError(f"{where}: gains must be a list of {{match, kp, kd, torque_limit}}")
    for i, r in enumerate(data["gains"]):
        try:
            rules.append((str(r["match"]), float(r["kp"]), float(r["kd"]), float(r["torque_limit"])))
        except (KeyError, TypeError, ValueError):
            raise RobotError(f"{where}: gains[{i}] needs match, kp, kd and torque_limit") from None
    name = str(data.get("name", p.stem))
    feet = _str_list(data["feet"], f"{where}: feet")
    if len(feet) != 2:
        raise RobotError(f"{where}: feet must name two bodies (left, right)")
    cam = data.get("head_camera") or {}
    if not isinstance(cam, dict):
        raise RobotError(f"{where}: head_camera must be a mapping")
    try:
        camera = CameraSpec(
            name=str(cam.get("name", "head_camera")),
            fovy_deg=float(cam.get("fovy_deg", 42.6)),
            body=cam.get("body"),
            pos=tuple(float(v) for v in cam["pos"]) if "pos" in cam else None,  # type: ignore[arg-type]
            xyaxes=tuple(float(v) for v in cam["xyaxes"]) if "xyaxes" in cam else None,  # type: ignore[arg-type]
        )
        pose = {str(k): float(v) for k, v in (data.get("default_pose") or {}).items()}
        timestep = float(data.get("timestep", 0.005))
    except (TypeError, ValueError) as e:
        raise RobotError(f"{where}: bad value: {e}") from None
    collisions = data.get("collisions", "all")
    if collisions not in ("all", "feet-only"):
        raise RobotError(f"{where}: collisions must be 'all' or 'feet-only'")
    spec = RobotSpec(
        name=name,
        mjcf=(p.parent / str(data["mjcf"])).resolve(),
        legs=g["legs"],
        waist=g["waist"],
        arms=g["arms"],
        grippers=g["grippers"],
        gains=resolve_gains(joints, rules, name),
        default_pose=pose,
        feet=(feet[0], feet[1]),
        pelvis=str(data["pelvis"]),
        torso=str(data["torso"]),
        imu_site=str(data["imu_site"]),
        head_camera=camera,
        locked_joints=_str_list(data.get("locked_joints"), f"{where}: locked_joints"),
        collisions=collisions,
        timestep=timestep,
        description=str(data.get("description", "")),
        source=str(p.resolve()),
    )
    spec.check()
    return spec
