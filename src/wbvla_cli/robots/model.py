"""Turn a :class:`RobotSpec` into a MuJoCo model: PD actuators, locked joints, head camera, contacts.

Every robot gets the same treatment, so that gains and torque limits live only in the spec:
existing actuators are removed and one position actuator per actuated joint is added in
``spec.actuated_joints`` order (PD inside the physics: ``tau = kp (q* - q) - kd qdot``, clamped to
the torque limit), locked joints are welded, and foot contact sensors are added.
"""

from __future__ import annotations

import mujoco

from wbvla_cli.errors import RobotError
from wbvla_cli.robots.spec import RobotSpec

# contact sensor intprm: data fields (bit 0 found, bit 1 force), reduce 3 = netforce, 1 slot
_CONTACT_DATA_FOUND_FORCE = (1 << 0) | (1 << 1)
_CONTACT_REDUCE_NETFORCE = 3


def _first_line(e: BaseException) -> str:
    text = str(e).strip().splitlines()
    return text[0] if text else type(e).__name__


def load_mjspec(spec: RobotSpec) -> mujoco.MjSpec:
    try:
        return mujoco.MjSpec.from_file(str(spec.mjcf))
    except Exception as e:  # mujoco raises ValueError with the parser's message
        raise RobotError(f"robot '{spec.name}': MJCF {spec.mjcf} does not load: {_first_line(e)}") from None


def robot_mjspec(spec: RobotSpec) -> mujoco.MjSpec:
    """The robot's MjSpec with wbvla's actuators, sensors and camera; raises RobotError on a bad spec."""
    ms = load_mjspec(spec)
    ms.option.timestep = spec.timestep
    names = {j.name for j in ms.joints}
    for j in spec.actuated_joints + spec.locked_joints:
        if j not in names:
            raise RobotError(f"robot '{spec.name}': joint '{j}' is not in {spec.mjcf.name}")
    bodies = {b.name for b in ms.bodies}
    for role, b in (
        ("pelvis", spec.pelvis),
        ("torso", spec.torso),
        ("left foot", spec.feet[0]),
        ("right foot", spec.feet[1]),
    ):
        if b not in bodies:
            raise RobotError(f"robot '{spec.name}': {role} body '{b}' is not in {spec.mjcf.name}")
    if spec.imu_site not in {s.name for s in ms.sites}:
        raise RobotError(f"robot '{spec.name}': IMU site '{spec.imu_site}' is not in {spec.mjcf.name}")

    # actuators: ours only, in spec order
    for a in list(ms.actuators):
        ms.delete(a)
    for k in list(ms.keys):  # keyframes of the original joint layout no longer apply
        ms.delete(k)
    for j in spec.locked_joints:
        ms.delete(ms.joint(j))
    for j in spec.actuated_joints:
        g = spec.gains[j]
        act = ms.add_actuator(name=j, target=j, trntype=mujoco.mjtTrn.mjTRN_JOINT)
        act.set_to_position(kp=g.kp, kv=g.kd)
        jnt = ms.joint(j)
        act.forcelimited = mujoco.mjtLimited.mjLIMITED_TRUE
        act.forcerange = [-g.torque_limit, g.torque_limit]
        if jnt.range[1] > jnt.range[0]:
            act.ctrllimited = mujoco.mjtLimited.mjLIMITED_TRUE
            act.ctrlrange = list(jnt.range)

    foot_bodies = set(spec.feet)
    if spec.collisions == "feet-only":
        for geom in ms.geoms:
            body = geom.parent
            if body.name not in foot_bodies and (geom.contype or geom.conaffinity) and body.name != "world":
                geom.contype = 0
                geom.conaffinity = 0

    # head camera
    cam = spec.head_camera
    if cam.body is not None:
        if cam.body not in bodies:
            raise RobotError(f"robot '{spec.name}': camera body '{cam.body}' is not in {spec.mjcf.name}")
        c = ms.body(cam.body).add_camera(name=cam.name, fovy=cam.fovy_deg)
        if cam.pos is not None:
            c.pos = list(cam.pos)
        if cam.xyaxes is not None:
            c.alt.xyaxes = list(cam.xyaxes)
            c.alt.type = mujoco.mjtOrientation.mjORIENTATION_XYAXES
    elif cam.name not in {c.name for c in ms.cameras}:
        raise RobotError(f"robot '{spec.name}': head camera '{cam.name}' is not in {spec.mjcf.name}")
    else:
        ms.camera(cam.name).fovy = cam.fovy_deg

    for side, foot in zip(("left", "right"), spec.feet, strict=True):
        ms.add_sensor(
            name=f"wbvla_{side}_foot_contact",
            type=mujoco.mjtSensor.mjSENS_CONTACT,
            objtype=mujoco.mjtObj.mjOBJ_BODY,
            objname=foot,
            intprm=[_CONTACT_DATA_FOUND_FORCE, _CONTACT_REDUCE_NETFORCE, 1],
        )
    return ms


def compile_spec(ms: mujoco.MjSpec, what: str) -> mujoco.MjModel:
    try:
        return ms.compile()
    except Exception as e:
        raise RobotError(f"{what} does not compile: {_first_line(e)}") from None


def compile_robot(spec: RobotSpec) -> mujoco.MjModel:
    return compile_spec(robot_mjspec(spec), f"robot '{spec.name}' ({spec.mjcf.name})")
