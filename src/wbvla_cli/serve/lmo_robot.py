"""The robot side's own LMO loop: whole-body actions onto a robot's joints through an exported LMO policy.

On the paper's robot the RL policy runs on the onboard computer (App. C): each 50 Hz control period it reads
the encoders and the IMU, turns the VLA's locomotion command into leg targets with the exported policy
(ONNX Runtime, the sidecar's observation layout, :class:`~wbvla_cli.lmo.runtime.PolicyRunner`), and sends
one PD target per actuated joint: the legs from the policy, the arms and grippers from the VLA's action.
:class:`LmoRobot` is that loop's :class:`~wbvla_cli.serve.robot.Robot`; what it needs of the hardware is a
:class:`Joints`, a real robot's driver or the task suite's MuJoCo world
(:class:`~wbvla_cli.serve.sim_robot.WorldJoints`, for ``--sim``).

Imports numpy (and array-api-compat's numpy namespace), onnxruntime (through the exported policy) and the robot's
spec only: no torch, no MuJoCo.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np

from wbvla_cli.contracts import (
    LMO_RATE_HZ,
    MAX_SQUAT_DROP,
    EpisodeStart,
    Proprioception,
    RobotObservation,
    WholeBodyAction,
)
from wbvla_cli.errors import ConfigError


@dataclass(frozen=True)
class JointReading:
    """One control period's measurements, joints in the robot's actuated-joint order."""

    time: float  # s since the episode started (the robot's clock)
    joint_pos: np.ndarray  # (J,) rad
    joint_vel: np.ndarray  # (J,) rad/s
    base_quat: np.ndarray  # (4,) pelvis orientation, wxyz
    base_ang_vel: np.ndarray  # (3,) body rates in the pelvis frame, rad/s (the IMU's gyro)
    projected_gravity: np.ndarray  # (3,) the gravity direction in the pelvis frame (the IMU's attitude)
    stance_height: float  # pelvis height above the floor, m
    # (3,) x, y (m) and yaw (rad) of the pelvis in a fixed frame, from the robot's state estimator; None
    # where the driver has none (a sidecar's station keeping is then off: LmoRobot.start says so)
    odometry: np.ndarray | None = None


class Joints(Protocol):
    """What :class:`LmoRobot` needs of a robot's hardware (or a simulator standing in for it).

    ``lower`` / ``upper`` are the actuated joints' limits; a gripper is open at its upper limit and closed at
    its lower one (the convention of wbvla's robot models). ``write`` holds the targets for one control
    period: a robot's driver sends them and waits for the period's end, a simulator steps its physics."""

    lower: np.ndarray
    upper: np.ndarray
    nominal_height: float  # the standing pelvis height, m
    instruction: str  # what the operator asked for

    def read(self) -> JointReading: ...

    def head_image(self, size: int) -> np.ndarray: ...

    def write(self, targets: np.ndarray) -> None: ...


class LmoRobot:
    """A :class:`~wbvla_cli.serve.robot.Robot` whose legs are driven by an exported LMO (or velocity) policy.

    ``controller`` is a shipped controller's name (``x2-lmo``, ``x2-velocity``), a ``train-lmo`` run or an
    export directory; its sidecar must name ``robot``'s spec and the control rate of the loop."""

    def __init__(self, joints: Joints, robot, controller: str, image_size: int):
        from wbvla_cli.lmo import controllers as P

        kind, path = P.resolve(controller.removeprefix("lmo:"))
        if kind != "exported" or path is None:
            raise ConfigError(
                f"--controller {controller}: not a train-lmo run, export directory or policy.json"
            )
        self.ctl = P.ExportedController(path, robot, 1)
        if abs(self.ctl.control_rate - LMO_RATE_HZ) > 1e-9:
            raise ConfigError(f"--controller {controller}: trained at {self.ctl.control_rate:g} Hz, the robot loop "
                              f"runs at {LMO_RATE_HZ:g} Hz")  # fmt: skip
        self.joints, self.robot, self.image_size = joints, robot, int(image_size)
        self.legs, self.arms = robot.group_slice("legs"), robot.group_slice("arms")
        self.grippers = robot.group_slice("grippers")
        self.grip_open = np.asarray(joints.upper, np.float64)[self.grippers]
        self.grip_closed = np.asarray(joints.lower, np.float64)[self.grippers]
        self.targets = robot.default_vector()
        self.notice: str | None = None

    def start(self) -> EpisodeStart:
        self.ctl.reset()
        self.notice = None  # said by the robot loop at the start
        runner = self.ctl.runner
        kept = [w for w, k in (("station", runner.station), ("course", runner.course)) if k is not None]
        if kept and self.joints.read().odometry is None:
            self.notice = f"{' and '.join(kept)} keeping off: the robot's driver gives no odometry"
        self.targets = self.robot.default_vector()
        self.targets[self.grippers] = self.grip_open
        self.joints.head_image(self.image_size)  # the first frame sets up the camera, before the loop
        lo, hi = np.asarray(self.joints.lower), np.asarray(self.joints.upper)
        return EpisodeStart(
            instruction=self.joints.instruction, robot=self.robot.name, arm_joints=tuple(self.robot.arms),
            arm_default=self.targets[self.arms].copy(), arm_lower=lo[self.arms].copy(),
            arm_upper=hi[self.arms].copy(), stance_height=float(self.joints.nominal_height),
            image_size=self.image_size,
        )  # fmt: skip

    def observe(self, with_image: bool) -> RobotObservation:
        r = self.joints.read()
        image = self.joints.head_image(self.image_size) if with_image else None
        proprio = Proprioception(
            r.joint_pos.copy(), r.joint_vel.copy(), r.base_quat.copy(), float(r.stance_height)
        )
        return RobotObservation(r.time, image, proprio, self.joints.instruction)

    def command(self, action: WholeBodyAction) -> np.ndarray:
        """The LMO policy's command u_t from the action: flags rounded to {-1, 0, 1} (or cruise velocities
        for a velocity policy), h* clipped to the squat range below the standing height."""
        u = np.asarray(action.command, np.float64)
        h = self.joints.nominal_height
        h_star = float(np.clip(u[3], h - MAX_SQUAT_DROP, h))
        flags = np.clip(np.round(u[:3]), -1.0, 1.0)
        if self.ctl.mode == "discrete":
            return np.array([[*flags, h_star]])
        return np.array([[*(flags * self.ctl.cruise), h_star]])

    def apply(self, action: WholeBodyAction) -> None:
        """One 50 Hz control period: arm and gripper targets from the action, leg targets from the policy."""
        from wbvla_cli.lmo.runtime import RobotState

        r = self.joints.read()
        lo, hi = np.asarray(self.joints.lower), np.asarray(self.joints.upper)
        t = self.targets.copy()
        t[self.arms] = np.clip(np.asarray(action.arm, np.float64), lo[self.arms], hi[self.arms])
        closure = np.clip(np.asarray(action.gripper, np.float64), 0.0, 1.0)
        t[self.grippers] = self.grip_open + closure * (self.grip_closed - self.grip_open)
        odometry = None if r.odometry is None else np.asarray(r.odometry, np.float64)[None]
        state = RobotState(
            r.base_ang_vel[None], r.projected_gravity[None], r.joint_pos[None], r.joint_vel[None], odometry
        )
        legs, _ = self.ctl.runner.act(state, self.command(action), t[None].copy())
        t[self.legs] = legs[0, self.legs]
        self.targets = t
        self.joints.write(t)
