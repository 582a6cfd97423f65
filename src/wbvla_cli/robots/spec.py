"""Typed robot specs: what every stage needs to know about a humanoid beyond its MJCF.

A :class:`RobotSpec` names the actuated joints in groups of a fixed order (legs, waist, arms,
grippers), the default standing pose, PD gains and torque limits per joint, the feet, pelvis and
torso bodies, the IMU site and the egocentric head camera. The joint order of
:attr:`RobotSpec.actuated_joints` is the action and observation order used everywhere.
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import numpy as np

from wbvla_cli.errors import RobotError

GROUPS = ("legs", "waist", "arms", "grippers")


@dataclass(frozen=True)
class CameraSpec:
    """An RGB camera. Either the MJCF declares ``name``, or ``body``/``pos``/``xyaxes`` add it.

    ``fovy_deg`` is the vertical field of view; pixels are square, so for a W x H render the
    intrinsics are fx = fy = (H / 2) / tan(fovy / 2), cx = W / 2, cy = H / 2.
    """

    name: str = "head_camera"
    fovy_deg: float = 42.6
    body: str | None = None
    pos: tuple[float, float, float] | None = None
    xyaxes: tuple[float, float, float, float, float, float] | None = None

    def intrinsics(self, width: int, height: int) -> np.ndarray:
        """3x3 pinhole matrix K for a ``width`` x ``height`` render."""
        f = (height / 2.0) / math.tan(math.radians(self.fovy_deg) / 2.0)
        return np.array([[f, 0.0, width / 2.0], [0.0, f, height / 2.0], [0.0, 0.0, 1.0]])


@dataclass(frozen=True)
class JointGains:
    kp: float
    kd: float
    torque_limit: float


@dataclass(frozen=True)
class RobotSpec:
    name: str
    mjcf: Path
    legs: tuple[str, ...]
    waist: tuple[str, ...]
    arms: tuple[str, ...]
    grippers: tuple[str, ...]
    gains: Mapping[str, JointGains]
    default_pose: Mapping[str, float]
    feet: tuple[str, str]
    pelvis: str
    torso: str
    imu_site: str
    head_camera: CameraSpec = field(default_factory=CameraSpec)
    locked_joints: tuple[str, ...] = ()
    collisions: Literal["all", "feet-only"] = "all"
    timestep: float = 0.005
    description: str = ""
    source: str = "builtin"

    # ------------------------------------------------------------------ derived
    @property
    def actuated_joints(self) -> tuple[str, ...]:
        """All actuated joints, groups in the fixed order legs, waist, arms, grippers."""
        return self.legs + self.waist + self.arms + self.grippers

    def group_slice(self, group: str) -> slice:
        """Slice of ``group`` in :attr:`actuated_joints`."""
        if group not in GROUPS:
            raise KeyError(group)
        start = 0
        for g in GROUPS:
            n = len(getattr(self, g))
            if g == group:
                return slice(start, start + n)
            start += n
        raise KeyError(group)  # pragma: no cover

    def default_vector(self) -> np.ndarray:
        return np.array([self.default_pose.get(j, 0.0) for j in self.actuated_joints], dtype=np.float64)

    def gain_vectors(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        kp = np.array([self.gains[j].kp for j in self.actuated_joints])
        kd = np.array([self.gains[j].kd for j in self.actuated_joints])
        tl = np.array([self.gains[j].torque_limit for j in self.actuated_joints])
        return kp, kd, tl

    def check(self) -> None:
        """Internal consistency (names against the MJCF are checked when the model is built)."""
        joints = self.actuated_joints
        if len(joints) != len(set(joints)):
            dup = sorted({j for j in joints if joints.count(j) > 1})
            raise RobotError(f"robot '{self.name}': joints listed twice in the groups: {', '.join(dup)}")
        if not self.legs:
            raise RobotError(f"robot '{self.name}': the legs group is empty")
        missing = [j for j in joints if j not in self.gains]
        if missing:
            raise RobotError(f"robot '{self.name}': no PD gains for joint {missing[0]}")
        for j, g in self.gains.items():
            if not (g.kp > 0 and g.kd >= 0 and g.torque_limit > 0):
                raise RobotError(f"robot '{self.name}': joint {j} needs kp > 0, kd >= 0, torque_limit > 0")
        unknown = [j for j in self.default_pose if j not in joints]
        if unknown:
            raise RobotError(
                f"robot '{self.name}': default pose names joint {unknown[0]}, which is not in a group"
            )
        if set(self.locked_joints) & set(joints):
            raise RobotError(f"robot '{self.name}': a locked joint is also in a group")
        if not self.mjcf.is_file():
            raise RobotError(f"robot '{self.name}': MJCF not found: {self.mjcf}")


def resolve_gains(
    joints: Sequence[str], rules: Sequence[tuple[str, float, float, float]], robot: str
) -> dict[str, JointGains]:
    """Per-joint gains from ordered ``(regex, kp, kd, torque_limit)`` rules; the first full match wins."""
    out: dict[str, JointGains] = {}
    compiled = []
    for pattern, kp, kd, tl in rules:
        try:
            compiled.append((re.compile(pattern), kp, kd, tl))
        except re.error as e:
            raise RobotError(f"robot '{robot}': bad gain pattern {pattern!r}: {e}") from None
    for j in joints:
        for rx, kp, kd, tl in compiled:
            if rx.fullmatch(j):
                out[j] = JointGains(float(kp), float(kd), float(tl))
                break
        else:
            raise RobotError(f"robot '{robot}': no gain rule matches joint {j}")
    return out
