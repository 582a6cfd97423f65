"""The default robot: wbvla's own MJCF with the AgiBot X2 prototype's joint layout (not the vendor model)."""

from __future__ import annotations

from importlib import resources
from pathlib import Path

from wbvla_cli.robots.spec import CameraSpec, RobotSpec, resolve_gains

SIDES = ("left", "right")
LEG = ("hip_pitch", "hip_roll", "hip_yaw", "knee", "ankle_pitch", "ankle_roll")
ARM = ("shoulder_pitch", "shoulder_roll", "shoulder_yaw", "elbow", "wrist_yaw", "wrist_pitch", "wrist_roll")

# Static PD standing needs the two ankles' pitch stiffness above m g h (35 kg x 9.81 x 0.65 m ~ 220 Nm/rad).
# (regex, kp [Nm/rad or N/m], kd [Nms/rad], torque limit [Nm or N]); first full match wins.
GAIN_RULES = (
    (r".*_hip_(pitch|roll)", 200.0, 5.0, 120.0),
    (r".*_hip_yaw", 120.0, 3.0, 80.0),
    (r".*_knee", 250.0, 6.0, 150.0),
    (r".*_ankle_pitch", 300.0, 6.0, 80.0),
    (r".*_ankle_roll", 150.0, 3.0, 60.0),
    (r"waist_yaw", 150.0, 4.0, 80.0),
    (r".*_shoulder_.*", 60.0, 2.0, 36.0),
    (r".*_elbow", 50.0, 1.5, 30.0),
    (r".*_wrist_.*", 15.0, 0.5, 10.0),
    (r".*_gripper", 400.0, 10.0, 30.0),
)


def mjcf_path() -> Path:
    return Path(str(resources.files("wbvla_cli.robots") / "assets" / "x2" / "x2.xml"))


def spec() -> RobotSpec:
    legs = tuple(f"{s}_{j}" for s in SIDES for j in LEG)
    arms = tuple(f"{s}_{j}" for s in SIDES for j in ARM)
    grippers = ("left_gripper", "right_gripper")
    joints = legs + ("waist_yaw",) + arms + grippers
    pose = {}
    for s, sign in (("left", 1.0), ("right", -1.0)):
        pose.update({f"{s}_hip_pitch": -0.25, f"{s}_knee": 0.5, f"{s}_ankle_pitch": -0.25})
        pose.update({f"{s}_shoulder_pitch": -0.2, f"{s}_shoulder_roll": 0.15 * sign, f"{s}_elbow": 0.6})
    return RobotSpec(
        name="x2",
        mjcf=mjcf_path(),
        legs=legs,
        waist=("waist_yaw",),
        arms=arms,
        grippers=grippers,
        gains=resolve_gains(joints, GAIN_RULES, "x2"),
        default_pose=pose,
        feet=("left_foot", "right_foot"),
        pelvis="pelvis",
        torso="torso",
        imu_site="imu",
        head_camera=CameraSpec(name="head_camera", fovy_deg=42.6),
        timestep=0.005,
        description="wbvla's X2-layout humanoid: 6-DoF legs, 1-DoF waist, 7-DoF arms, parallel grippers (~35 kg, ~1.3 m)",
    )
