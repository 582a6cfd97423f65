"""Reward terms of the LMO policy (paper App. A.2, reward table), one small pure function each.

Every function takes a :class:`RewardState` (numpy arrays or torch tensors for N envs) and :class:`RewardParams` and returns
an (N,) array; the environment multiplies it by the term's weight and the control period and logs each term.
Weights live in the config (:mod:`wbvla_cli.lmo.config`), with the table's Stage I and Stage II values.

Choices where the table's sketch is ambiguous (each unit-tested against a hand-computed case):
- tracking kernels are ``exp(-k e^2)`` with the table's k = 4 (configurable per term in ``RewardParams``);
  velocities in the base frame, the yaw rate about the base z axis.
- vertical velocity suppression is ``v_z^2`` (the sketch writes ``v_z``, whose sign would reward sinking).
- hip deviation uses hip roll and yaw (hip pitch must move to walk); ankle deviation uses ankle roll.
- knee deviation (squat): ``sum (q_knee - q_knee_ref(h_ref))^2``, with the knee angle the squat posture solver
  gives for the stance-height reference (linear between the standing and the deepest squat posture).
- DoF acceleration is ``sum ((qd_t - qd_{t-1}) / dt)^2`` (the usual form; the table's 2.5e-7 matches it).
- joint power is ``sum |tau * qd| + 0.2 * sum (tau * qd)^2``.
- terms that the table lists with a positive weight but that are penalties return values <= 0:
  foot and knee lateral spacing ``min(spacing - d_min, 0)`` (a narrower stance than d_min is penalised, a
  wider one not rewarded without bound) and contact momentum ``-sum |v_z F_z|``.
- no-fly rewards single support only while a locomotion flag is on (standing keeps both feet down).
- foot slip is the horizontal speed of feet in contact; stumble fires when a foot's horizontal contact force
  exceeds 3x its vertical force.
- feet air time pays ``T_air - 0.5`` at touchdown while moving (the legged_gym form).
- action vanish penalises PD targets beyond the joint limits; roll action zero is ``sum a_roll^2``.
- J_dir (Stage II, paper Eq. 2) is charged once, when a segment without yaw intent ends.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from wbvla_cli.arrays import namespace

Array = Any  # numpy array or torch tensor


@dataclass
class RewardState:
    """Everything the terms read, for N envs. Leg arrays are (N, L) in the robot's leg order."""

    dt: float
    lin_vel: np.ndarray  # (N, 3) base frame
    ang_vel: np.ndarray  # (N, 3) base frame
    gravity: np.ndarray  # (N, 3) projected gravity, base frame
    v_ref: np.ndarray  # (N, 3) shaped reference (v_x, v_y, w_z)
    base_height: np.ndarray  # (N,)
    h_ref: np.ndarray  # (N,)
    moving: np.ndarray  # (N,) bool: a locomotion flag is on
    q: np.ndarray  # (N, L)
    qd: np.ndarray  # (N, L)
    qd_prev: np.ndarray  # (N, L)
    q_default: np.ndarray  # (L,)
    q_target: np.ndarray  # (N, L) PD targets
    q_lower: np.ndarray  # (L,)
    q_upper: np.ndarray  # (L,)
    qd_limit: np.ndarray  # (L,)
    tau: np.ndarray  # (N, L) actuator torques
    tau_limit: np.ndarray  # (L,)
    kp: np.ndarray  # (L,)
    knee_ref: np.ndarray  # (N, 2)
    knee_idx: np.ndarray  # (2,) into legs
    hip_idx: np.ndarray  # into legs (hip roll and yaw)
    ankle_idx: np.ndarray  # into legs (ankle roll)
    roll_idx: np.ndarray  # into actions (hip and ankle roll)
    action: np.ndarray  # (N, A)
    action_prev: np.ndarray  # (N, A)
    action_prev2: np.ndarray  # (N, A)
    foot_contact: np.ndarray  # (N, 2) bool
    first_contact: np.ndarray  # (N, 2) bool: touched down this step
    air_time: np.ndarray  # (N, 2) s in the air before this step's touchdown
    foot_z: np.ndarray  # (N, 2) sole height above the ground
    foot_vel: np.ndarray  # (N, 2, 3) world
    foot_force: np.ndarray  # (N, 2, 3) world ground reaction
    foot_corner_z: np.ndarray  # (N, 2, 4) heights of each sole's corners
    foot_y: np.ndarray  # (N, 2) lateral foot position, base frame
    foot_toe_heel_y: np.ndarray  # (N, 2, 2) lateral toe and heel positions, base frame
    knee_y: np.ndarray  # (N, 2) lateral knee position, base frame
    j_dir: np.ndarray  # (N,) J_dir charged this step (0 when no segment ended)
    stance_ref: np.ndarray | None = None  # (N, 2) bool: the gait clock's expected contact (None: no clock)
    # where the integrated reference says the base should be, minus where it is (LmoEnv's anchor): planar in
    # m (N, 2), heading in rad (N,); None where the environment keeps no anchor
    pos_err: np.ndarray | None = None
    yaw_err: np.ndarray | None = None
    xp: Any = field(default=None, repr=False)  # the arrays' namespace (numpy or torch), found from them

    def __post_init__(self) -> None:
        if self.xp is None:
            self.xp = namespace(self.lin_vel)


@dataclass(frozen=True)
class RewardParams:
    track_k_lin: float = 4.0
    track_k_yaw: float = 4.0
    track_k_height: float = 4.0
    soft_limit: float = 0.95  # fraction of the joint range before the limit penalty starts
    air_time_target_s: float = 0.5
    clearance_m: float = 0.08
    feet_d_min_m: float = 0.16
    knee_d_min_m: float = 0.16
    contact_force_n: float = 500.0
    stumble_ratio: float = 3.0
    swing_height_m: float = 0.08  # gait clock: the sole height a swing foot should reach
    track_k_pos: float = 20.0  # anchor terms: exp(-k e^2), e in m (0.1 m: 0.82, 0.3 m: 0.16)
    track_k_heading: float = 10.0  # e in rad (0.1 rad: 0.90, 0.3 rad: 0.41)


S = RewardState
P = RewardParams


# ------------------------------------------------------------------ intent execution
def track_lin_x(s: S, p: P) -> Array:
    return s.xp.exp(-p.track_k_lin * (s.lin_vel[:, 0] - s.v_ref[:, 0]) ** 2)


def track_lin_y(s: S, p: P) -> Array:
    return s.xp.exp(-p.track_k_lin * (s.lin_vel[:, 1] - s.v_ref[:, 1]) ** 2)


def track_yaw(s: S, p: P) -> Array:
    return s.xp.exp(-p.track_k_yaw * (s.ang_vel[:, 2] - s.v_ref[:, 2]) ** 2)


def track_height(s: S, p: P) -> Array:
    return s.xp.exp(-p.track_k_height * (s.base_height - s.h_ref) ** 2)


def lin_vel_z(s: S, p: P) -> Array:
    return s.lin_vel[:, 2] ** 2


def ang_vel_xy(s: S, p: P) -> Array:
    return s.xp.sum(s.ang_vel[:, :2] ** 2, axis=1)


# ------------------------------------------------------------------ posture and joints
def orientation(s: S, p: P) -> Array:
    return s.xp.sum(s.gravity[:, :2] ** 2, axis=1)


def hip_deviation(s: S, p: P) -> Array:
    d = s.q[:, s.hip_idx] - s.q_default[s.hip_idx]
    return s.xp.sum(d**2, axis=1)


def ankle_deviation(s: S, p: P) -> Array:
    d = s.q[:, s.ankle_idx] - s.q_default[s.ankle_idx]
    return s.xp.sum(d**2, axis=1)


def knee_deviation(s: S, p: P) -> Array:
    return s.xp.sum((s.q[:, s.knee_idx] - s.knee_ref) ** 2, axis=1)


def dof_acc(s: S, p: P) -> Array:
    return s.xp.sum(((s.qd - s.qd_prev) / s.dt) ** 2, axis=1)


def dof_pos_limits(s: S, p: P) -> Array:
    mid = 0.5 * (s.q_lower + s.q_upper)
    half = 0.5 * (s.q_upper - s.q_lower) * p.soft_limit
    lo, hi = mid - half, mid + half
    return s.xp.sum(s.xp.maximum(lo - s.q, 0.0) + s.xp.maximum(s.q - hi, 0.0), axis=1)


def dof_vel(s: S, p: P) -> Array:
    return s.xp.sum(s.qd**2, axis=1)


def dof_vel_limits(s: S, p: P) -> Array:
    return s.xp.sum(s.xp.maximum(s.xp.abs(s.qd) - s.qd_limit * p.soft_limit, 0.0), axis=1)


def torque_limits(s: S, p: P) -> Array:
    return s.xp.sum(s.xp.maximum(s.xp.abs(s.tau) - s.tau_limit * p.soft_limit, 0.0), axis=1)


# ------------------------------------------------------------------ locomotion structure
def feet_air_time(s: S, p: P) -> Array:
    r = s.xp.sum((s.air_time - p.air_time_target_s) * s.first_contact, axis=1)
    return r * s.moving


def foot_clearance(s: S, p: P) -> Array:
    speed = s.xp.linalg.vector_norm(s.foot_vel[:, :, :2], axis=2)
    return s.xp.sum((p.clearance_m - s.foot_z) ** 2 * speed * ~s.foot_contact, axis=1)


def feet_spacing(s: S, p: P) -> Array:
    return s.xp.minimum(s.xp.abs(s.foot_y[:, 0] - s.foot_y[:, 1]) - p.feet_d_min_m, 0.0)


def knee_spacing(s: S, p: P) -> Array:
    return s.xp.minimum(s.xp.abs(s.knee_y[:, 0] - s.knee_y[:, 1]) - p.knee_d_min_m, 0.0)


def feet_ground_parallel(s: S, p: P) -> Array:
    return s.xp.sum(s.xp.var(s.foot_corner_z, axis=2), axis=1)


def feet_parallel(s: S, p: P) -> Array:
    d = s.foot_toe_heel_y[:, 0, :] - s.foot_toe_heel_y[:, 1, :]  # (N, 2): toe and heel lateral gaps
    return s.xp.var(d, axis=1)


def no_fly(s: S, p: P) -> Array:
    single = s.xp.sum(s.foot_contact, axis=1) == 1
    return s.xp.astype(single & s.moving, s.base_height.dtype)


def gait_contact(s: S, p: P) -> Array:
    """Feet whose contact matches the gait clock's phase (both feet down while no flag is on): 0, 1 or 2."""
    if s.stance_ref is None:
        return s.xp.zeros_like(s.base_height)
    return s.xp.astype(
        s.xp.sum(s.xp.astype(s.foot_contact == s.stance_ref, s.base_height.dtype), axis=1),
        s.base_height.dtype,
    )


def swing_height(s: S, p: P) -> Array:
    """Squared miss of the swing height by feet the clock has in swing, while moving."""
    if s.stance_ref is None:
        return s.xp.zeros_like(s.base_height)
    swing = ~s.stance_ref & s.moving[:, None]
    return s.xp.sum((s.foot_z - p.swing_height_m) ** 2 * swing, axis=1)


def foot_slip(s: S, p: P) -> Array:
    speed = s.xp.linalg.vector_norm(s.foot_vel[:, :, :2], axis=2)
    return s.xp.sum(speed * s.foot_contact, axis=1)


def foot_stumble(s: S, p: P) -> Array:
    fxy = s.xp.linalg.vector_norm(s.foot_force[:, :, :2], axis=2)
    hit = s.xp.any(fxy > p.stumble_ratio * s.xp.abs(s.foot_force[:, :, 2]), axis=1)
    return s.xp.astype(hit, s.base_height.dtype)


# ------------------------------------------------------------------ energy and smoothness
def action_rate(s: S, p: P) -> Array:
    return s.xp.sum((s.action - s.action_prev) ** 2, axis=1)


def action_smoothness(s: S, p: P) -> Array:
    return s.xp.sum((s.action - 2 * s.action_prev + s.action_prev2) ** 2, axis=1)


def joint_power(s: S, p: P) -> Array:
    w = s.tau * s.qd
    return s.xp.sum(s.xp.abs(w), axis=1) + 0.2 * s.xp.sum(w**2, axis=1)


def torques(s: S, p: P) -> Array:
    return s.xp.sum(s.tau**2 / s.kp, axis=1)


def feet_contact_forces(s: S, p: P) -> Array:
    return s.xp.sum(s.xp.maximum(s.foot_force[:, :, 2] - p.contact_force_n, 0.0), axis=1)


def contact_momentum(s: S, p: P) -> Array:
    return -s.xp.sum(s.xp.abs(s.foot_vel[:, :, 2] * s.foot_force[:, :, 2]), axis=1)


def action_vanish(s: S, p: P) -> Array:
    return s.xp.sum(
        s.xp.maximum(s.q_target - s.q_upper, 0.0) + s.xp.maximum(s.q_lower - s.q_target, 0.0), axis=1
    )


def roll_action_zero(s: S, p: P) -> Array:
    return s.xp.sum(s.action[:, s.roll_idx] ** 2, axis=1)


# ------------------------------------------------------------------ stability
def stand_still(s: S, p: P) -> Array:
    return s.xp.sum(s.action**2, axis=1) * ~s.moving


def joint_tracking_error(s: S, p: P) -> Array:
    return s.xp.sum((s.q - s.q_target) ** 2, axis=1)


def direction(s: S, p: P) -> Array:
    return s.j_dir


# ------------------------------------------------------------------ stop-and-settle (wbvla's additions)
def track_position(s: S, p: P) -> Array:
    """Position of the base against the integrated reference (the anchor): covering the commanded distance,
    stopping where the reference stops, and returning to the spot after a push at a zero command."""
    if s.pos_err is None:
        return s.xp.zeros_like(s.base_height)
    return s.xp.exp(-p.track_k_pos * s.xp.sum(s.pos_err**2, axis=1))


def track_heading(s: S, p: P) -> Array:
    """Heading against the integrated yaw reference: turning as far as commanded, holding it otherwise."""
    if s.yaw_err is None:
        return s.xp.zeros_like(s.base_height)
    return s.xp.exp(-p.track_k_heading * s.yaw_err**2)


TERMS: dict[str, Callable[[S, P], Array]] = {
    f.__name__: f
    for f in (
        track_lin_x, track_lin_y, track_yaw, track_height, lin_vel_z, ang_vel_xy,
        orientation, hip_deviation, ankle_deviation, knee_deviation, dof_acc, dof_pos_limits, dof_vel,
        dof_vel_limits, torque_limits,
        feet_air_time, foot_clearance, feet_spacing, knee_spacing, feet_ground_parallel, feet_parallel, no_fly,
        foot_slip, foot_stumble, gait_contact, swing_height,
        action_rate, action_smoothness, joint_power, torques, feet_contact_forces, contact_momentum,
        action_vanish, roll_action_zero,
        stand_still, joint_tracking_error, direction, track_position, track_heading,
    )
}  # fmt: skip

# The paper's reward table: (Stage I, Stage II) weights. J_dir is Stage II only (Sec. 3.2, Eq. 2).
PAPER_WEIGHTS: dict[str, tuple[float, float]] = {
    "track_lin_x": (1.5, 1.8),
    "track_lin_y": (1.0, 1.2),
    "track_yaw": (2.0, 2.0),
    "track_height": (2.0, 2.0),
    "lin_vel_z": (-0.5, -0.75),
    "ang_vel_xy": (-0.025, -0.05),
    "orientation": (-1.5, -1.5),
    "hip_deviation": (-0.2, -0.2),
    "ankle_deviation": (-0.5, -0.5),
    "knee_deviation": (-0.75, -0.75),
    "dof_acc": (-2.5e-7, -2.5e-7),
    "dof_pos_limits": (-2.0, -2.0),
    "dof_vel": (-1e-4, -1e-4),
    "dof_vel_limits": (-0.002, -0.002),
    "torque_limits": (-0.1, -0.1),
    "feet_air_time": (0.05, 0.05),
    "foot_clearance": (-0.25, -0.25),
    "feet_spacing": (0.5, 0.5),
    "knee_spacing": (1.0, 1.0),
    "feet_ground_parallel": (-2.0, -2.0),
    "feet_parallel": (-3.0, -3.0),
    "no_fly": (0.75, 0.75),
    "foot_slip": (-0.25, -0.25),
    "foot_stumble": (-1.5, -1.5),
    "action_rate": (-0.01, -0.01),
    "action_smoothness": (-0.05, -0.05),
    "joint_power": (-2.0e-5, -2.0e-5),
    "torques": (-2.5e-6, -2.5e-6),
    "feet_contact_forces": (-0.00025, -0.00025),
    "contact_momentum": (0.00025, 0.00025),
    "action_vanish": (-1.0, -1.0),
    "roll_action_zero": (-0.05, -0.1),
    "stand_still": (-0.05, -0.1),
    "joint_tracking_error": (-0.1, -0.1),
    "direction": (0.0, -1.0),
}
# wbvla's additions for the gait clock (not in the paper's table; on when LmoEnvConfig.gait_period_s > 0)
GAIT_WEIGHTS: dict[str, tuple[float, float]] = {
    "gait_contact": (0.6, 0.6),
    "swing_height": (-20.0, -20.0),
}
# wbvla's stop-and-settle terms (docs/lmo.md): off unless a config weights them (reward_weights)
ANCHOR_WEIGHTS: dict[str, tuple[float, float]] = {
    "track_position": (0.0, 0.0),
    "track_heading": (0.0, 0.0),
}
if set(PAPER_WEIGHTS) | set(GAIT_WEIGHTS) | set(ANCHOR_WEIGHTS) != set(TERMS):  # pragma: no cover
    raise RuntimeError("PAPER_WEIGHTS, GAIT_WEIGHTS, ANCHOR_WEIGHTS and TERMS name different reward terms")


def stage_weights(stage: int) -> dict[str, float]:
    return {k: v[stage - 1] for k, v in PAPER_WEIGHTS.items()}


def compute(state: S, params: P, weights: dict[str, float]) -> tuple[Array, dict[str, Array]]:
    """Total reward (N,) = dt * sum_k w_k r_k, and each weighted, dt-scaled term (for logging)."""
    total = state.xp.zeros_like(state.base_height)
    terms: dict[str, Array] = {}
    for name, w in weights.items():
        if w == 0.0:
            continue
        r = TERMS[name](state, params) * (w * state.dt)
        terms[name] = r
        total += r
    return total, terms
