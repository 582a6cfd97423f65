"""The discrete command interface u_t = [s_x, s_y, s_psi, h*] and its reference shaping (paper Sec. 3.2, App. A.2).

Reference shaping. The paper writes ``v_ref = v_goal * tanh(alpha * (s - s_bar))`` with ``s_bar`` an
exponentially smoothed flag. Taken literally, that reference is a pulse: it decays back to zero while the flag
stays on, since ``s_bar -> s``. We implement the evident intent, a saturating gate applied to the smoothed flag:

    s_bar <- (1 - lam) * s_bar + lam * s                  (exponential smoothing, as in the paper)
    v_ref  = v_goal * tanh(alpha * s_bar) / tanh(alpha)  (saturating, normalised so that s_bar = s gives s*v_goal)

It rises monotonically to ``s * v_goal`` on switch-on and back to 0 on switch-off (no overshoot: ``s_bar`` moves
monotonically toward ``s`` and tanh is monotone), and its rate is bounded:
``|dv_ref| <= v_goal * alpha / tanh(alpha) * lam * |s - s_bar| <= 2 * lam * v_goal * alpha / tanh(alpha)`` per step.
``s_bar`` snaps to ``s`` once within ``snap`` so that the steady state is exact.

Command segments (for J_dir): a segment starts when the flags leave all-zero, and ends when they are all zero
again and the base has settled (or ``settle_timeout_s`` after the stop).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from wbvla_cli.arrays import Arrays, arrays_of
from wbvla_cli.contracts import CRUISE_SPEED


def wrap_angle(a):
    """Wrap angles to [-pi, pi) (numpy arrays, tensors, or anything numpy takes)."""
    if not hasattr(a, "shape"):
        a = np.asarray(a)
    return (a + math.pi) % (2 * math.pi) - math.pi


@dataclass(frozen=True)
class ShapingConfig:
    smoothing: float = 0.1  # lam: per control step
    alpha: float = 2.0
    snap: float = 1e-4
    height_rate_mps: float = 0.25  # stance-height reference moves at most this fast


class ReferenceShaper:
    """Per-env smoothed flags and the shaped references v_ref (N, 3) and h_ref (N,) (numpy by default, or
    the arrays of ``arrays``)."""

    def __init__(self, num_envs: int, cfg: ShapingConfig, control_dt: float, arrays: Arrays | None = None):
        self.cfg = cfg
        self.dt = control_dt
        self.A = A = arrays or Arrays.numpy()
        self.s_bar = A.zeros((num_envs, 3))
        self.h_ref = A.zeros(num_envs)
        self._norm = math.tanh(cfg.alpha)

    def reset(self, ids: np.ndarray, height: np.ndarray, flags: np.ndarray | None = None) -> None:
        self.s_bar[ids] = 0.0 if flags is None else flags
        self.h_ref[ids] = height

    def step(
        self, flags: np.ndarray, v_goal: np.ndarray, h_star: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """Advance one control step. flags (N, 3) in {-1, 0, 1}, v_goal (N, 3) >= 0, h_star (N,)."""
        c = self.cfg
        self.s_bar += c.smoothing * (flags - self.s_bar)
        xp = self.A.xp
        close = xp.abs(flags - self.s_bar) < c.snap
        self.s_bar[close] = flags[close]
        v_ref = v_goal * xp.tanh(c.alpha * self.s_bar) / self._norm
        dh = xp.clip(h_star - self.h_ref, min=-c.height_rate_mps * self.dt, max=c.height_rate_mps * self.dt)
        self.h_ref += dh
        return v_ref, self.A.copy(self.h_ref)

    def max_step_change(self, v_goal: float) -> float:
        """The bound on |v_ref(t+1) - v_ref(t)| for a goal speed ``v_goal``."""
        c = self.cfg
        return 2.0 * c.smoothing * v_goal * c.alpha / self._norm


class SegmentTracker:
    """Detects command segments per env and yields J_dir = |wrap(psi_end - psi_start)| when one ends.

    A segment without yaw intent (s_psi stayed 0) is charged at its end; segments with yaw intent are not.
    """

    def __init__(self, num_envs: int, settle_speed: float = 0.05, settle_timeout_steps: int = 75,
                 arrays: Arrays | None = None):  # fmt: skip
        self.A = A = arrays or Arrays.numpy()
        self.active = A.zeros_bool(num_envs)
        self.stopping = A.zeros_bool(num_envs)
        self.yaw_intent = A.zeros_bool(num_envs)
        self.psi_start = A.zeros(num_envs)
        self.stop_steps = A.zeros_int(num_envs)
        self.settle_speed = settle_speed
        self.timeout = settle_timeout_steps

    def reset(self, ids: np.ndarray) -> None:
        self.active[ids] = False
        self.stopping[ids] = False
        self.yaw_intent[ids] = False
        self.stop_steps[ids] = 0

    def step(self, flags: np.ndarray, yaw: np.ndarray, speed: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """flags (N, 3), base yaw (N,), base planar+yaw speed (N,). Returns (ended (N,) bool, J_dir (N,))."""
        xp = self.A.xp
        moving = xp.any(flags != 0, axis=1)
        start = moving & ~self.active
        self.psi_start[start] = yaw[start]
        self.yaw_intent[start] = False
        self.active |= start
        self.stopping[moving] = False
        self.stop_steps[moving] = 0
        self.yaw_intent |= self.active & (flags[:, 2] != 0)
        newly_stopping = self.active & ~moving & ~self.stopping
        self.stopping |= newly_stopping
        self.stop_steps[self.stopping] += 1
        settled = self.stopping & ((speed < self.settle_speed) | (self.stop_steps >= self.timeout))
        j_dir = xp.where(settled & ~self.yaw_intent, xp.abs(wrap_angle(yaw - self.psi_start)), 0.0)
        self.active[settled] = False
        self.stopping[settled] = False
        self.stop_steps[settled] = 0
        return settled, j_dir


@dataclass(frozen=True)
class CommandConfig:
    """How commands are drawn. ``mode``: "discrete" (LMO flags) or "velocity" (continuous, the HOMIE-style baseline).

    Discrete: each segment either moves (flags set, mostly one axis) or stands still (all flags 0). The goal
    speed per active axis is ``U[0, v_max]`` (``goal: uniform``, Stage I) or the cruising speed
    (``goal: fixed``, Stage II). Velocity: each segment draws (v_x, v_y, w_z) uniformly in +-v_max, zeroed with
    probability ``p_still``. Both draw the stance height h* below the nominal height with probability ``p_squat``.
    """

    mode: str = "discrete"
    goal: str = "uniform"
    v_max: tuple[float, float, float] = (0.5, 0.4, 0.6)
    cruise: tuple[float, float, float] = CRUISE_SPEED
    move_s: tuple[float, float] = (2.0, 5.0)
    still_s: tuple[float, float] = (1.0, 3.0)
    p_still: float = 0.25
    p_single_axis: float = 0.8
    p_squat: float = 0.25
    squat_drop_m: tuple[float, float] = (0.0, 0.15)
    # discrete: how often x, y or yaw is a segment's (first) axis, relative weights
    axis_weights: tuple[float, float, float] = (1.0, 1.0, 1.0)


class CommandSampler:
    """Per-env command timelines. Arrays: flags (N, 3) in {-1,0,1}, v_goal (N, 3) >= 0, h_star (N,)."""

    def __init__(self, num_envs: int, cfg: CommandConfig, control_dt: float, nominal_height: float, rng):
        # rng: a numpy Generator (numpy arrays) or an Arrays (its backend and its draws)
        self.cfg, self.dt, self.h_nom = cfg, control_dt, nominal_height
        self.A = A = arrays_of(rng)
        self.flags = A.zeros((num_envs, 3))
        self.v_goal = A.zeros((num_envs, 3))
        self.h_star = A.full(num_envs, nominal_height)
        self.steps_left = A.zeros_int(num_envs)
        self.moving_segment = A.zeros_bool(num_envs)

    def _steps(self, lo_hi: tuple[float, float], n: int):
        xp = self.A.xp
        return xp.astype(xp.clip(xp.round(self.A.uniform(*lo_hi, size=n) / self.dt), min=1), xp.int64)

    def reset(self, ids: np.ndarray) -> None:
        """Episodes start standing still for a short while, then follow the timeline."""
        self.flags[ids] = 0.0
        self.v_goal[ids] = 0.0
        self.h_star[ids] = self.h_nom
        self.moving_segment[ids] = False
        self.steps_left[ids] = self._steps((0.5, 1.5), len(ids))

    def resample(self, ids) -> None:
        c, A, n = self.cfg, self.A, len(ids)
        if n == 0:
            return
        xp = A.xp
        # alternate: after a moving segment comes a still one with probability 0.5, otherwise draw
        still = A.random(n) < xp.where(self.moving_segment[ids], 0.5, c.p_still)
        vmax = A.asarray(c.v_max)
        if c.mode == "velocity":
            cmd = A.uniform(-1, 1, size=(n, 3)) * vmax
            single = A.random(n) < c.p_single_axis
            axis = A.integers(0, 3, size=n)
            mask = xp.where(single[:, None], xp.eye(3, dtype=A.float, device=A.device)[axis], 1.0)
            cmd = cmd * mask
            cmd[still] = 0.0
            flags = xp.sign(cmd)
            goal = xp.abs(cmd)
        else:
            flags = A.zeros((n, 3))
            w = np.asarray(c.axis_weights, dtype=np.float64)
            axis = A.integers(0, 3, size=n) if np.all(w == w[0]) else A.choice(3, size=n, p=w / w.sum())
            flags[A.arange(n), axis] = A.choice([-1.0, 1.0], size=n)
            combo = A.random(n) >= c.p_single_axis
            extra = A.choice([-1.0, 0.0, 1.0], size=(n, 3))
            flags = xp.where(combo[:, None] & (flags == 0), extra, flags)
            flags[still] = 0.0
            if c.goal == "fixed":
                goal = xp.broadcast_to(A.asarray(c.cruise), (n, 3))
            else:
                goal = A.uniform(0.0, 1.0, size=(n, 3)) * vmax
            goal = goal * (flags != 0)
        self.flags[ids] = flags
        self.v_goal[ids] = goal
        squat = A.random(n) < c.p_squat
        drop = A.uniform(*c.squat_drop_m, size=n)
        self.h_star[ids] = self.h_nom - xp.where(squat, drop, 0.0)
        moving = ~still
        self.moving_segment[ids] = moving
        dur = xp.where(moving, self._steps(c.move_s, n), self._steps(c.still_s, n))
        self.steps_left[ids] = dur

    def step(self) -> None:
        self.steps_left -= 1
        self.resample(self.A.flatnonzero(self.steps_left <= 0))

    @property
    def observation(self) -> np.ndarray:
        """u_t (N, 4): the flags and h* (discrete), or the commanded velocities and h* (velocity)."""
        xp = self.A.xp
        if self.cfg.mode == "velocity":
            return xp.concat([self.flags * self.v_goal, self.h_star[:, None]], axis=1)
        return xp.concat([self.flags, self.h_star[:, None]], axis=1)
