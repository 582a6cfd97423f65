"""The seams between wbvla's parts, typed: what a robot observes, what a whole-body action is, and the three
kinds of thing that turn one into the other.

Three words, three interfaces (each a :class:`typing.Protocol`):

- a **locomotion controller** (:class:`LocomotionController`): the lower-body policy (LMO or velocity
  baseline) for n simulated envs; eval-sim's Table-4 protocols run it. Implementations:
  :mod:`wbvla_cli.lmo.controllers` (``stand``, exported policies, the shipped ``x2-lmo``).
- an **executor** (:class:`Executor`): what turns the locomotion command into base and leg motion in the
  task suite at 50 Hz (``kinematic``, ``lmo:RUN``; :mod:`wbvla_cli.tasks.executors`).
- a **task policy** (:class:`TaskPolicy`): head RGB, proprioception and the instruction in, a
  :class:`WholeBodyAction` out, at about 10 Hz (a finetuned VLA, ``python:MODULE:FACTORY``). It sees only
  what a robot has (:class:`RobotObservation`). The scripted teleoperator is the one privileged policy
  (:class:`PrivilegedTaskPolicy`): it reads the simulator through :class:`PrivilegedObservation`.

Named constants where a number is a contract between parts.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, ClassVar, Literal, Protocol, runtime_checkable

import numpy as np

# ---------------------------------------------------------------------------- numbers that are contracts
ARM_DOF = 14  # two 7-joint arms, AgiBot World's order: left 0-6, right 7-13
GRIPPERS = 2  # closures, 0 open .. 1 closed (left, right)
COMMAND_DIM = 4  # the LMO interface u = (s_x, s_y, s_psi, h*)
FLAG_AXES = ("x", "y", "yaw")  # the flags s_x, s_y, s_psi in command order, as options name them
LMO_RATE_HZ = 50.0  # the lower-body controller's loop (paper App. C)
CONTROL_DT = 1.0 / LMO_RATE_HZ
VLA_RATE_HZ = 10.0  # the VLA's rate (paper App. C: "about 10 Hz")
# cruise speeds a flag of the discrete command maps to: forward m/s, lateral m/s, yaw rad/s
CRUISE_SPEED: tuple[float, float, float] = (0.3, 0.3, 0.3)
MAX_SQUAT_DROP = 0.15  # the deepest stance the LMO interface commands: m below the standing pelvis height


# ---------------------------------------------------------------------------- observations
@dataclass(frozen=True)
class Proprioception:
    """What the robot's encoders and IMU give (no world state)."""

    joint_pos: np.ndarray  # (J,) actuated joints in RobotSpec.actuated_joints order, rad
    joint_vel: np.ndarray  # (J,) rad/s
    base_quat: np.ndarray  # (4,) pelvis orientation, wxyz
    stance_height: float  # pelvis height above the floor, m


@dataclass(frozen=True)
class RobotObservation:
    """One policy tick's input on a robot: the head camera, proprioception, the instruction and time."""

    time: float  # s since the instruction was given
    head_rgb: np.ndarray | None  # (H, W, 3) uint8, when the policy asked for images
    proprio: Proprioception
    instruction: str

    # the flat names recorders and older policies read
    @property
    def image(self) -> np.ndarray | None:
        return self.head_rgb

    @property
    def joint_pos(self) -> np.ndarray:
        return self.proprio.joint_pos

    @property
    def joint_vel(self) -> np.ndarray:
        return self.proprio.joint_vel

    @property
    def base_quat(self) -> np.ndarray:
        return self.proprio.base_quat

    @property
    def stance_height(self) -> float:
        return self.proprio.stance_height


@dataclass(frozen=True)
class PrivilegedObservation:
    """The scripted teleoperator's view: what the robot has, and the simulator itself (a TaskWorld)."""

    robot: RobotObservation
    world: Any


@dataclass(frozen=True)
class EpisodeStart:
    """What a task policy is told when an episode starts (all of it known on a real robot)."""

    instruction: str
    robot: str
    arm_joints: tuple[str, ...]  # (ARM_DOF,) names, the order of WholeBodyAction.arm
    arm_default: np.ndarray  # (ARM_DOF,) the default arm pose, rad
    arm_lower: np.ndarray  # (ARM_DOF,) joint limits, rad
    arm_upper: np.ndarray
    stance_height: float  # the standing pelvis height h_nom, m (h* lies in [h_nom - MAX_SQUAT_DROP, h_nom])
    image_size: int  # side of head_rgb, px (0: no images)


# ---------------------------------------------------------------------------- the action
@dataclass(frozen=True)
class WholeBodyAction:
    """One whole-body action: arm joint targets, gripper closures and the LMO locomotion command.

    ``command`` is (s_x, s_y, s_psi, h*): the flags in {-1, 0, 1} (forward/backward, left/right, turn
    left/right) and the stance height in m. ``to_wire`` / ``from_wire`` give one float vector of
    :data:`WIRE_DIM` for a message; ``from_wire`` refuses wrong shapes and non-finite values in one line.
    """

    arm: np.ndarray  # (ARM_DOF,) rad
    gripper: np.ndarray  # (GRIPPERS,) 0..1
    command: np.ndarray  # (COMMAND_DIM,)

    FIELDS: ClassVar[tuple[tuple[str, int], ...]] = (
        ("arm", ARM_DOF),
        ("gripper", GRIPPERS),
        ("command", COMMAND_DIM),
    )

    @classmethod
    def coerce(cls, value: Any) -> WholeBodyAction:
        """A WholeBodyAction, or an (arm, gripper, command) triple of array-likes."""
        if isinstance(value, cls):
            return value
        if isinstance(value, Sequence) and len(value) == 3:
            arm, grip, cmd = (np.asarray(v, dtype=np.float64).ravel() for v in value)
            return cls(arm, grip, cmd)
        raise TypeError(f"a task policy returned {type(value).__name__}; expected a WholeBodyAction")

    @property
    def flags(self) -> np.ndarray:
        """(3,) the rounded locomotion flags."""
        return np.round(np.asarray(self.command[:3], dtype=np.float64))

    @property
    def stance_height(self) -> float:
        return float(self.command[3])

    def to_wire(self) -> np.ndarray:
        """(WIRE_DIM,) float64, the fields one after another in :attr:`FIELDS` order (arm | gripper | command)."""
        return WholeBodyAction.stack_wire((self,))[0]

    @staticmethod
    def stack_wire(actions: Sequence[WholeBodyAction], dtype: Any = np.float64) -> np.ndarray:
        """(len(actions), WIRE_DIM): each action's :meth:`to_wire` as one row, in one numpy call (a server
        builds them for every reply, where each numpy call shows on the round trip)."""
        parts = [x for a in actions for x in (a.arm, a.gripper, a.command)]
        if [x.shape for x in parts] != _FIELD_SHAPES * len(actions):
            bad = next(
                a for a in actions if (a.arm.shape, a.gripper.shape, a.command.shape) != tuple(_FIELD_SHAPES)
            )
            raise ValueError(f"action fields have shapes {bad.arm.shape}, {bad.gripper.shape}, {bad.command.shape}; "
                             f"expected ({ARM_DOF},), ({GRIPPERS},), ({COMMAND_DIM},)")  # fmt: skip
        if not parts:
            return np.empty((0, WIRE_DIM), dtype)
        return np.concatenate(parts, dtype=dtype, casting="unsafe").reshape(len(actions), WIRE_DIM)

    @classmethod
    def from_wire(cls, v: Any) -> WholeBodyAction:
        a = np.asarray(v, dtype=np.float64)
        if a.shape != (WIRE_DIM,):
            layout = " | ".join(f"{name} {n}" for name, n in cls.FIELDS)
            raise ValueError(f"action vector has shape {a.shape}; expected ({WIRE_DIM},) = {layout}")
        if not np.isfinite(a).all():
            raise ValueError("action vector is not finite")
        return cls(a[:ARM_DOF].copy(), a[ARM_DOF : ARM_DOF + GRIPPERS].copy(), a[ARM_DOF + GRIPPERS :].copy())


WIRE_DIM = ARM_DOF + GRIPPERS + COMMAND_DIM  # an action on the wire: arm targets | grippers | command
_FIELD_SHAPES = [(ARM_DOF,), (GRIPPERS,), (COMMAND_DIM,)]


# ---------------------------------------------------------------------------- the three interfaces
@runtime_checkable
class TaskPolicy(Protocol):
    """A learned (or external) task policy: sees only what a robot has."""

    needs_image: bool

    def reset(self, start: EpisodeStart) -> None: ...

    def act(self, obs: RobotObservation) -> WholeBodyAction: ...


@runtime_checkable
class PrivilegedTaskPolicy(Protocol):
    """The scripted teleoperator: reads the simulator (layout, object poses) to act."""

    privileged: Literal[True]
    needs_image: bool

    def reset_privileged(self, world: Any, executor: Executor) -> None: ...

    def act(self, obs: PrivilegedObservation) -> WholeBodyAction: ...


@runtime_checkable
class Executor(Protocol):
    """Turns the locomotion command into base and leg motion in a TaskWorld, at LMO_RATE_HZ."""

    name: str

    def reset(self, world: Any) -> None: ...

    def step(self, command: np.ndarray) -> None:
        """Advance one control period under ``command`` (COMMAND_DIM,) = (s_x, s_y, s_psi, h*)."""
        ...


@runtime_checkable
class LocomotionController(Protocol):
    """A lower-body controller for n simulated envs (eval-sim's protocols, the lmo:RUN executor)."""

    name: str
    kind: str  # "builtin" or "exported"

    def reset(self, ids: np.ndarray | None = None) -> None: ...

    def act(self, sim: Any, command: np.ndarray, targets: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """command (n, COMMAND_DIM) as velocities (v_x, v_y, w_z, h*); writes leg PD targets into
        ``targets`` (n, J); returns (targets, ok (n,) bool: False where the policy output was not finite)."""
        ...
