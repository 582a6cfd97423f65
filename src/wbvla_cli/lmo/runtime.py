"""Running an exported LMO policy on a simulator (or a robot): the robot-side half of the sidecar contract.

:class:`PolicyRunner` builds observation frames exactly as the training environment lays them out (the
sidecar's ``observation.frame``), keeps the history and the previous action, and turns the policy's actions
into PD targets ``default + scale * action`` for the leg joints. It reads state through a small
:class:`RobotState` so that the same code serves the batched simulator and a robot.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from array_api_compat import device as array_device

from wbvla_cli.arrays import Arrays, namespace
from wbvla_cli.contracts import CRUISE_SPEED
from wbvla_cli.errors import ConfigError
from wbvla_cli.lmo.commands import ReferenceShaper, ShapingConfig, wrap_angle

# where the recovery latch measures its tilt from the baseline: in "any" posture, or only in a "squat"
BASELINE_POSTURES = ("any", "squat")
SQUAT_MARGIN_M = 0.02  # a commanded height this far below nominal is a squat


def _still(mode: str) -> float:
    """The largest |u| of an axis that asks for no motion: a flag below 0.5 (discrete), a velocity up to 1e-3."""
    return 0.5 if mode == "discrete" else 1e-3


def moving(command, mode: str):
    """(N,) bool: a command u_t (N, >=3, the policy's units) asks for motion: a flag on (discrete) or a
    velocity above 1e-3."""
    xp = namespace(command)
    return xp.any(xp.abs(command[:, :3]) > _still(mode), axis=1)


# the station offset's leash (m, rad: the anchor is dragged along beyond it; an error beyond it earns the
# stop-and-settle terms nothing anyway) and its observation scale (x, y, yaw), shared by the training env
STATION_LEASH = (0.5, 0.6)
STATION_SCALE = (4.0, 4.0, 2.0)


def advance_anchor(anchor_xy, anchor_yaw, v_ref, base_xy, yaw, dt: float, leash=STATION_LEASH):
    """One control step of the anchor (numpy or torch): the shaped reference v_ref (N, 3, in the reference's
    own heading frame) integrated, then the anchor kept within ``leash`` of the base. Returns (anchor_xy,
    anchor_yaw, (anchor - base) in the base's heading frame (N, 2), heading offset (N,))."""
    xp = namespace(anchor_xy)
    anchor_yaw = anchor_yaw + v_ref[:, 2] * dt
    c, s = xp.cos(anchor_yaw), xp.sin(anchor_yaw)
    step = xp.stack([c * v_ref[:, 0] - s * v_ref[:, 1], s * v_ref[:, 0] + c * v_ref[:, 1]], axis=1) * dt
    d = anchor_xy + step - base_xy
    d = d * (leash[0] / xp.clip(xp.linalg.vector_norm(d, axis=1), min=leash[0]))[:, None]
    dyaw = xp.clip(wrap_angle(anchor_yaw - yaw), min=-leash[1], max=leash[1])
    cy, sy = xp.cos(yaw), xp.sin(yaw)
    local = xp.stack([cy * d[:, 0] + sy * d[:, 1], -sy * d[:, 0] + cy * d[:, 1]], axis=1)
    return base_xy + d, yaw + dyaw, local, dyaw


class StationOffset:
    """The policy's observed station offset (sidecar ``observation.extra`` entry ``station_offset``): the
    training env's anchor rebuilt from odometry. The reference of the operator's command (discrete: the
    sidecar's shaping at the fixed goal speed; velocity: the command itself) is integrated from the last reset
    and kept within a leash of the base; the observation is (anchor - base) in the base's heading frame and
    the heading offset, scaled, while the command is still, and zeros while it asks for motion.

    ``anchor`` (a run-time setting of the block): "reference" (default, as trained) keeps the reference's
    anchor, so a robot that fell short of a walk is told to cover the rest after the command drops (what the
    accuracy protocol scores); "stop" re-anchors where the robot is when a command drops to zero (the coasting
    reference still integrated from there), so an operator who stops the robot where it should be is obeyed."""

    def __init__(self, n: int, spec: dict, command_space: dict, control_dt: float):
        self.mode = str(command_space.get("mode"))
        shaping = dict(command_space.get("shaping") or {})
        if self.mode == "discrete" and (command_space.get("goal") != "fixed" or not shaping):
            raise ConfigError("a station_offset observation needs velocity commands, or discrete ones with a "
                              "fixed goal speed")  # fmt: skip
        self.scale = np.asarray(spec["scale"], dtype=np.float64)
        self.leash = (float(spec["leash_m"]), float(spec["leash_rad"]))
        self.anchor = str(spec.get("anchor", "reference"))
        if self.anchor not in ("reference", "stop"):
            raise ConfigError(f"station_offset anchor must be reference or stop (got {self.anchor!r})")
        # discrete: the flags shaped at the cruise speed; velocity: the command is the reference itself
        self.shaper = (
            ReferenceShaper(n, ShapingConfig(**shaping), control_dt) if self.mode == "discrete" else None
        )
        self.v_goal = np.broadcast_to(
            np.asarray(command_space.get("cruise", (0, 0, 0)), dtype=np.float64), (n, 3)
        )
        self.dt = control_dt
        self.anchor_xy = np.zeros((n, 2))
        self.anchor_yaw = np.zeros(n)
        self.fresh = np.ones(n, dtype=bool)
        self.was_moving = np.zeros(n, dtype=bool)

    def reset(self, ids: np.ndarray) -> None:
        self.fresh[ids] = True
        self.was_moving[ids] = False

    def __call__(self, command: np.ndarray, odometry: np.ndarray) -> np.ndarray:
        """(N, 4) operator command and (N, 3) odometry -> the (N, 3) observation block. A robot just reset
        anchors where it stands (offset zero, as the env's first observation of an episode)."""
        old = ~self.fresh
        u = np.asarray(command, dtype=np.float64)
        now = moving(u, self.mode)
        if self.anchor == "stop":  # a command just dropped: the anchor starts again where the robot is
            drop = self.was_moving & ~now
            self.anchor_xy = np.where(drop[:, None], odometry[:, :2], self.anchor_xy)
            self.anchor_yaw = np.where(drop, odometry[:, 2], self.anchor_yaw)
        self.was_moving = now
        v_ref = u[:, :3] if self.shaper is None else self.shaper.step(u[:, :3], self.v_goal, u[:, 3])[0]
        xy, yaw, local, dyaw = advance_anchor(self.anchor_xy, self.anchor_yaw, v_ref, odometry[:, :2],
                                              odometry[:, 2], self.dt, self.leash)  # fmt: skip
        self.anchor_xy = np.where(old[:, None], xy, odometry[:, :2])
        self.anchor_yaw = np.where(old, yaw, odometry[:, 2])
        block = np.concatenate([local, dyaw[:, None]], axis=1) * old[:, None]
        if self.fresh.any():
            ids = np.flatnonzero(self.fresh)
            if self.shaper is not None:
                self.shaper.reset(ids, u[ids, 3])
            self.fresh[:] = False
        return block * self.scale * ~now[:, None]


class RecoveryLatch:
    """Recovery stepping: whether the gait clock and the stepping reference run although no flag is on.

    A standing robot that is pushed must step to stay up, but at a zero command the reference is off and the
    stand-still terms punish leg motion, so it never learns to. The latch turns stepping on while the IMU
    reports a disturbance, the base tilted by more than ``tilt`` (|g_xy| of the projected gravity) or turning
    faster than ``rate`` rad/s (|w|), and holds it for ``hold_steps`` control steps after the last such
    reading. Computed from what a robot measures (the IMU), so the runtime reproduces the training env's
    clock exactly. ``tilt`` and ``rate`` 0: off.

    With ``baseline_steps`` > 0 the tilt is measured from a baseline, the projected gravity averaged
    exponentially over that many control steps, instead of from upright: a push tilts the base within a few
    tenths of a second and is caught as before, but the lean a posture holds (a squat with an arm reaching
    down, 0.2-0.3 of |g_xy| on x2-lmo) is no disturbance and no longer starts a stepping that walks the robot
    away. The baseline follows only while the latch is off: a push's lean stays a disturbance until the robot
    is back in the posture it was pushed from. Capture stepping then steps toward the tilt from that baseline.
    With ``posture`` "squat" the baseline applies only where the commanded height h* is more than
    ``SQUAT_MARGIN_M`` below ``nominal_height``: standing, the tilt is from upright (a push standing is
    caught as without a baseline); the baseline follows in every posture.

    ``release`` > 0 (below ``tilt``) is hysteresis: a tripped latch is held while the tilt stays above
    ``release``, so that the hold does not run out while the robot still leans from a push (a recovery
    released at 0.19 of a 0.2 threshold is cut off half way). 0: ``tilt``.
    """

    def __init__(
        self,
        n: int,
        tilt: float,
        rate: float,
        hold_steps: int,
        arrays: Arrays | None = None,
        capture: float = 0.0,
        baseline_steps: int = 0,
        posture: str = "any",
        nominal_height: float = 0.0,
        release: float = 0.0,
    ):
        if not 0 <= release <= max(tilt, 0.0):
            raise ConfigError(f"recovery release tilt {release}: between 0 and the tilt {tilt}")
        self.release = float(release)
        if posture not in BASELINE_POSTURES:
            raise ConfigError(f"recovery baseline posture {posture!r}: one of {', '.join(BASELINE_POSTURES)}")
        self.posture, self.nominal_height = posture, float(nominal_height)
        self.tilt, self.rate, self.hold = float(tilt), float(rate), int(hold_steps)
        self.capture = float(capture)
        self.baseline_steps = int(baseline_steps)
        self.A = arrays or Arrays.numpy()
        self.left = self.A.zeros_int(n)
        # the tilt of the last update, from the baseline where there is one (capture stepping)
        self.gravity = self.A.zeros((n, 3))
        self.base = self.A.zeros((n, 3))  # the baseline gravity (baseline_steps > 0)
        self.fresh = self.A.ones_bool(n)

    @property
    def enabled(self) -> bool:
        return self.tilt > 0 or self.rate > 0

    def update(self, gravity: np.ndarray, ang_vel: np.ndarray, h_star=None) -> np.ndarray:
        """(N, 3) projected gravity and body rates (base frame, unscaled) -> (N,) bool: stepping to recover.
        ``h_star``: (N,) commanded heights (m), needed with ``posture`` "squat"."""
        A, xp = self.A, self.A.xp
        hit = A.zeros_bool(len(gravity))
        if not self.enabled:
            return hit
        tilt = gravity
        if self.baseline_steps > 0:
            self.base = xp.where(self.fresh[:, None], gravity, self.base)  # a reset starts from its posture
            self.fresh[:] = False
            tilt = gravity - self.base
            if self.posture == "squat":
                if h_star is None:
                    raise ValueError("a recovery baseline by posture needs the commanded heights")
                squat = h_star < self.nominal_height - SQUAT_MARGIN_M
                tilt = xp.where(squat[:, None], tilt, gravity)
            calm = (self.left == 0)[:, None]
            self.base = xp.where(calm, self.base + (gravity - self.base) / self.baseline_steps, self.base)
        if self.tilt > 0:
            level = self.tilt
            if self.release > 0:
                level = xp.where(self.left > 0, self.release, self.tilt)
            hit |= xp.hypot(tilt[:, 0], tilt[:, 1]) > level
        if self.rate > 0:
            hit |= xp.linalg.vector_norm(ang_vel, axis=1) > self.rate
        self.left = xp.where(hit, self.hold, xp.clip(self.left - 1, min=0))
        self.gravity = tilt
        return self.left > 0

    def reset(self, ids: np.ndarray) -> None:
        self.left[ids] = 0
        self.fresh[ids] = True

    def steer(self, direction):
        """The sweep direction (N, 3) of a command, steered where the latch holds and the command is zero
        (recovering): with ``capture`` > 0, ``capture * (g_x, g_y, 0)`` of the last update's tilt (the projected
        gravity, less the baseline where there is one),
        so that the robot steps where its base leans (a push forward pitches it forward: g_x > 0, a step
        forward); else unchanged."""
        if self.capture <= 0:
            return direction
        xp, g = namespace(direction), self.gravity
        cap = xp.stack([self.capture * g[:, 0], self.capture * g[:, 1], 0.0 * g[:, 2]], axis=1)
        recovering = (self.left > 0) & xp.all(direction == 0, axis=1)
        return xp.where(recovering[:, None], xp.astype(cap, direction.dtype), direction)


# where station keeping's anchor is: where the command dropped to zero, where the robot was last calm, or a
# lagging follower of the standing robot
ANCHORS = ("drop", "calm", "lag")


class StationKeeper:
    """Station keeping: while the command is zero, walk back to where the robot was when it went to zero.

    A push throws a standing robot of this size 0.3-0.5 m however it recovers (docs/model_card_x2.md): the
    recovery step that catches it moves the feet, and the policy, which observes no position, has no way back.
    The keeper reads the base's odometry (x, y, yaw in a fixed frame, as a robot's state estimator gives) and,
    while the command is zero, turns each axis's error in the base frame into the controller's own command: a
    flag toward the anchor (discrete), or the cruise speed toward it (velocity), once the error exceeds
    ``start`` and until it is back within ``stop`` (hysteresis, per axis: x and y in m, yaw in rad; ``start``
    0 rad: the heading is not kept). The anchor is the pose at the first update and wherever the command drops
    to zero (``anchor`` "drop"), followed for ``settle_steps`` after the drop (the coast of a stop); "calm":
    wherever the robot stood with the recovery latch off; "lag": it follows a standing robot exponentially over
    ``follow_steps``, so that a slow drift of the robot's own is let be and a push, faster, is undone. A walk
    back still on after ``give_up_steps`` ends where the robot is. Any command other than zero passes through
    unchanged and is obeyed as given. A run-time setting (sidecar ``command_space.
    station_keeping``), not trained: the policy sees the commands it was trained on."""

    def __init__(self, n: int, start: tuple[float, float], stop: tuple[float, float], mode: str, cruise,
                 anchor: str = "drop", settle_steps: int = 0, give_up_steps: int = 0,
                 follow_steps: int = 0):  # fmt: skip
        self.settle, self.give_up = int(settle_steps), int(give_up_steps)
        self.follow_steps = int(follow_steps)
        if anchor not in ANCHORS:
            raise ConfigError(f"station keeping anchor {anchor!r}: one of {', '.join(ANCHORS)}")
        self.follow = anchor
        (sm, sr), (pm, pr) = (float(x) for x in start), (float(x) for x in stop)
        if not (0 < pm < sm and (sr == 0 or 0 < pr < sr)):
            raise ConfigError(
                f"station keeping: stop ({pm:g} m, {pr:g} rad) must be above 0 and below start ({sm:g} m, {sr:g} rad)"
            )
        self.start, self.stop = np.array([sm, sm, sr]), np.array([pm, pm, pr])
        self.axes = np.array([True, True, sr > 0])  # start_rad 0: the heading is not kept
        self.mode, self.cruise = mode, np.asarray(cruise, dtype=np.float64).reshape(3)
        self.anchor = np.zeros((n, 3))
        self.on = np.zeros((n, 3), dtype=bool)
        self.was_zero = np.zeros(n, dtype=bool)
        self.fresh = np.ones(n, dtype=bool)
        self.since_drop = np.zeros(n, dtype=np.int64)  # control steps since the command dropped to zero
        self.keeping = np.zeros(n, dtype=np.int64)  # control steps the keeper has been walking back

    def reset(self, ids: np.ndarray) -> None:
        self.on[ids] = False
        self.fresh[ids] = True
        self.since_drop[ids] = 0
        self.keeping[ids] = 0

    def error(self, odometry: np.ndarray) -> np.ndarray:
        """(N, 3) the anchor's offset in the base frame: x ahead, y left (m), yaw (rad, wrapped)."""
        d = self.anchor[:, :2] - odometry[:, :2]
        c, s = np.cos(odometry[:, 2]), np.sin(odometry[:, 2])
        dyaw = wrap_angle(self.anchor[:, 2] - odometry[:, 2])
        return np.stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1], dyaw], axis=1)

    def update(
        self, command: np.ndarray, odometry: np.ndarray, disturbed: np.ndarray | None = None
    ) -> np.ndarray:
        """(N, 4) command in the policy's units and (N, 3) odometry -> the command to execute (a copy).
        ``disturbed`` (N,) bool: the recovery latch is on (anchor "calm")."""
        zero = ~moving(command, self.mode)
        self.since_drop = np.where(zero & self.was_zero, self.since_drop + 1, 0)
        reanchor = self.fresh | (zero & ~self.was_zero) | (self.since_drop < self.settle)
        if self.give_up > 0:  # walking back for this long without getting there: the spot is given up
            reanchor |= self.keeping >= self.give_up
        # "calm": a command is obeyed wherever it takes the robot; standing, the anchor follows if undisturbed
        if self.follow == "calm":
            calm = ~self.on.any(axis=1)
            if disturbed is not None:
                calm &= ~np.asarray(disturbed, dtype=bool)
            reanchor |= ~zero | calm
        self.anchor[reanchor] = odometry[reanchor]
        if self.follow == "lag" and self.follow_steps > 0:  # a slow drift is followed, a push outruns it
            lag = zero & ~reanchor & ~self.on.any(axis=1)
            d = odometry - self.anchor
            d[:, 2] = wrap_angle(d[:, 2])
            self.anchor[lag] += d[lag] / self.follow_steps
        self.fresh[:] = False
        self.was_zero = zero
        err = self.error(odometry)
        self.on = np.where(self.on, np.abs(err) > self.stop, np.abs(err) > self.start) & zero[:, None]
        self.on &= ~reanchor[:, None] & self.axes
        self.keeping = np.where(self.on.any(axis=1), self.keeping + 1, 0)
        step = np.sign(err) if self.mode == "discrete" else np.sign(err) * self.cruise
        out = np.array(command, dtype=np.float64, copy=True)
        out[:, :3] = np.where(self.on, step, out[:, :3])
        return out


def _keeper_block(meta: dict, key: str) -> tuple[dict, tuple, tuple] | None:
    """A keeper's sidecar block ``command_space.<key>`` with its (start_m, start_rad) and (stop_m, stop_rad),
    or None where the sidecar has none."""
    block = meta["command_space"].get(key)
    if not block:
        return None
    try:
        return block, (block["start_m"], block["start_rad"]), (block["stop_m"], block["stop_rad"])
    except (KeyError, TypeError):
        raise ConfigError(
            f"{key.replace('_', ' ')}: the sidecar's command_space.{key} needs start_m, stop_m, start_rad, stop_rad"
        ) from None


def station_keeper(meta: dict, n: int) -> StationKeeper | None:
    """The sidecar's station keeping (``command_space.station_keeping``: start_m, stop_m, start_rad,
    stop_rad), or None where it has none."""
    if (got := _keeper_block(meta, "station_keeping")) is None:
        return None
    sk, start, stop = got
    space = meta["command_space"]
    rate = float(meta.get("control_rate_hz", 50.0))
    return StationKeeper(n, start, stop, space["mode"], space.get("cruise", CRUISE_SPEED), str(sk.get("anchor", "drop")),
                         int(round(float(sk.get("settle_s", 0.0)) * rate)),
                         int(round(float(sk.get("give_up_s", 0.0)) * rate)),
                         int(round(float(sk.get("follow_s", 0.0)) * rate)))  # fmt: skip


class CourseKeeper:
    """Course keeping: while the command moves the robot, hold the axes it leaves at zero.

    A walk told to go straight drifts: x2-lmo's forward walk turns 0.17 rad over 1.5 m and ends 0.4 m to the
    side, its turn on the spot wanders 0.3 m (docs/model_card_x2.md, Course keeping). The keeper reads the
    base's odometry, as the station keeper does, and anchors the pose wherever the command changes (which axes
    it moves, and which way). Once the command has been held ``engage_steps``, each axis it leaves at zero is
    held at the anchor with the controller's own command: the heading (no turn commanded), the line of the
    walk (one translation axis commanded and no turn: the offset across it) and the spot (a turn alone: both
    translation axes, with ``spot``); an arc (a walk and a turn) keeps neither translation axis. An axis whose
    error exceeds ``start`` gets a flag toward the anchor (discrete), or ``gain`` times its error up to the
    cruise speed (velocity), until it is back within ``stop`` (hysteresis; x and y in m, yaw in rad;
    ``start`` 0: that kind of axis is not kept). The commanded axes pass through unchanged: the keeper
    steers, it does not set the pace. A zero command passes through (the station keeper's). A run-time
    setting (sidecar ``command_space.course_keeping``), not trained: the combined flags it sends are among
    those trained (a fifth of Stage II's moving segments).

    ``engaged_sweep`` (x, y, yaw factors): the stepping reference's sweep while the keeper is engaged (the
    command held ``engage_steps``), so that a long walk gets a faster, straighter gait while short steps and
    the first second of every walk keep the trained one (:attr:`engaged` says where)."""

    def __init__(self, n: int, start: tuple[float, float], stop: tuple[float, float], mode: str, cruise,
                 spot: bool = True, gain: float = 2.0, engage_steps: int = 0,
                 engaged_sweep=(1.0, 1.0, 1.0)):  # fmt: skip
        self.spot, self.gain, self.engage = bool(spot), float(gain), int(engage_steps)
        try:
            sweep = np.asarray(engaged_sweep, dtype=np.float64)
        except (TypeError, ValueError):  # a sidecar's string or map
            sweep = np.empty(0)
        if sweep.shape != (3,) or not np.all(np.isfinite(sweep)) or np.any(sweep < 0):
            raise ConfigError(
                f"course keeping: engaged_sweep {str(engaged_sweep)[:40]} is not 3 factors of 0 or more"
            )
        self.engaged_sweep = sweep
        self.engaged = np.zeros(n, dtype=bool)  # the command held engage_steps: the keeper steers
        (sm, sr), (pm, pr) = (float(x) for x in start), (float(x) for x in stop)
        if not ((sm == 0 or 0 < pm < sm) and (sr == 0 or 0 < pr < sr)) or sm == sr == 0:
            raise ConfigError(
                f"course keeping: stop ({pm:g} m, {pr:g} rad) must be above 0 and below start ({sm:g} m, "
                f"{sr:g} rad), and one start above 0"
            )
        self.start, self.stop = np.array([sm, sm, sr]), np.array([pm, pm, pr])
        self.kept = np.array([sm > 0, sm > 0, sr > 0])
        self.mode, self.cruise = mode, np.asarray(cruise, dtype=np.float64).reshape(3)
        self.anchor = np.zeros((n, 3))
        self.key = np.zeros((n, 3))
        self.on = np.zeros((n, 3), dtype=bool)
        self.fresh = np.ones(n, dtype=bool)
        self.age = np.zeros(n, dtype=np.int64)  # control steps since the anchor was set

    def reset(self, ids: np.ndarray) -> None:
        self.on[ids] = False
        self.fresh[ids] = True
        self.age[ids] = 0
        self.engaged[ids] = False

    def error(self, odometry: np.ndarray, key: np.ndarray) -> np.ndarray:
        """(N, 3) what is to be undone, in the base frame (x ahead, y left in m, yaw in rad): the heading where
        no turn is commanded, and where no turn is, the anchor frame's offset on each translation axis left at
        zero."""
        ca, sa = np.cos(self.anchor[:, 2]), np.sin(self.anchor[:, 2])
        d = odometry[:, :2] - self.anchor[:, :2]
        off = np.stack([ca * d[:, 0] + sa * d[:, 1], -sa * d[:, 0] + ca * d[:, 1]], axis=1)  # anchor frame
        walking = np.any(key[:, :2] != 0, axis=1, keepdims=True)
        turn = key[:, 2:3] != 0
        # the line of a straight walk; the spot of a turn alone (``spot``); an arc (walk and turn) holds neither
        held = (key[:, :2] == 0) & np.where(walking, ~turn, turn & self.spot)
        back = np.where(held, -off, 0.0)
        wx, wy = ca * back[:, 0] - sa * back[:, 1], sa * back[:, 0] + ca * back[:, 1]  # to the fixed frame
        c, s = np.cos(odometry[:, 2]), np.sin(odometry[:, 2])
        dyaw = np.where(key[:, 2] == 0, wrap_angle(self.anchor[:, 2] - odometry[:, 2]), 0.0)
        return np.stack([c * wx + s * wy, -s * wx + c * wy, dyaw], axis=1)

    def update(self, command: np.ndarray, odometry: np.ndarray) -> np.ndarray:
        """(N, 4) command in the policy's units and (N, 3) odometry -> the command to execute (a copy)."""
        c3 = np.asarray(command, dtype=np.float64)[:, :3]
        key = np.where(np.abs(c3) > _still(self.mode), np.sign(c3), 0.0)  # which axes move, and which way
        go = np.any(key != 0, axis=1)
        reanchor = self.fresh | np.any(key != self.key, axis=1) | ~go
        self.anchor[reanchor] = odometry[reanchor]
        self.key, self.fresh[:] = key, False
        self.age = np.where(reanchor, 0, self.age + 1)
        err = self.error(odometry, key)
        self.engaged = go & (self.age >= max(self.engage, 1))
        free = (key == 0) & self.kept & self.engaged[:, None]
        self.on = np.where(self.on, np.abs(err) > self.stop, np.abs(err) > self.start) & free
        if self.mode == "discrete":
            step = np.sign(err)
        else:  # a velocity controller is steered in proportion, up to its cruise speed
            step = np.clip(self.gain * err, -self.cruise, self.cruise)
        out = np.array(command, dtype=np.float64, copy=True)
        out[:, :3] = np.where(self.on, step, out[:, :3])
        return out


def course_keeper(meta: dict, n: int) -> CourseKeeper | None:
    """The sidecar's course keeping (``command_space.course_keeping``: start_m, stop_m, start_rad, stop_rad;
    spot, gain, engage_s, engaged_sweep), or None where it has none."""
    if (got := _keeper_block(meta, "course_keeping")) is None:
        return None
    ck, start, stop = got
    space = meta["command_space"]
    rate = float(meta.get("control_rate_hz", 50.0))
    return CourseKeeper(n, start, stop, space["mode"], space.get("cruise", CRUISE_SPEED), bool(ck.get("spot", True)),
                        float(ck.get("gain", 2.0)), int(round(float(ck.get("engage_s", 0.0)) * rate)),
                        ck.get("engaged_sweep", (1.0, 1.0, 1.0)))  # fmt: skip


class GaitReference:
    """The stepping reference of the gait clock, added to the leg PD targets while moving. (N,) phases -> (N, L).

    Lift: the swing leg (left in [stance, 1) of the stride, right half a stride later) flexes its knee by
    ``amp * sin(pi u)`` (u: progress through the swing) and its hip and ankle pitch by half of that each, the
    other way, so the sole stays level.

    Sweep (optional, ``sweep`` = hip pitch, hip roll, hip yaw amplitudes in rad at a unit direction): the foot
    of each leg travels with the commanded direction (N, 3) in [-1, 1] (x, y, yaw): from behind to ahead
    (``-cos(pi u)``) through the swing, and back, linearly, through the stance, so that the stance foot moves
    against the body as it would at the commanded speed. Ankle pitch and roll cancel the hip's pitch and roll
    so the sole stays level. The pattern is mirror-symmetric: mirroring swaps the legs, shifts the phase by
    half a stride and flips y and yaw."""

    def __init__(self, idx: np.ndarray, amp: float, stance: float, n_legs: int, sweep=(0.0, 0.0, 0.0)):
        # idx (2, 6): hip pitch, knee, ankle pitch, hip roll, hip yaw, ankle roll per side
        self.idx, self.amp, self.stance, self.n = idx, float(amp), float(stance), n_legs
        self.sweep = np.asarray(sweep, dtype=np.float64).reshape(3)

    @classmethod
    def for_robot(cls, robot, amp: float, stance: float, sweep=(0.0, 0.0, 0.0)) -> GaitReference:
        legs = list(robot.legs)
        rows = []
        need = ("hip_pitch", "knee", "ankle_pitch", "hip_roll", "hip_yaw", "ankle_roll")
        swept = np.any(np.asarray(sweep) != 0)
        for side in ("left", "right"):
            row = []
            for k, j in enumerate(need):
                hit = [
                    i
                    for i, n in enumerate(legs)
                    if n.startswith(side) and n.removesuffix("_joint").endswith(j)
                ]
                if len(hit) != 1 and (k < 3 or swept):
                    raise ConfigError(
                        f"robot '{robot.name}': the gait reference needs one '{side}*{j}' leg joint"
                    )
                row.append(hit[0] if len(hit) == 1 else -1)
            rows.append(row)
        return cls(np.array(rows), amp, stance, len(legs), sweep)

    def __call__(
        self, phase: np.ndarray, moving: np.ndarray, direction: np.ndarray | None = None
    ) -> np.ndarray:
        """Numpy arrays in, numpy out; tensors in, tensors out (on their device)."""
        xp = namespace(phase)
        out = xp.zeros((len(phase), self.n), dtype=phase.dtype, device=array_device(phase))
        d = (
            None
            if direction is None or not np.any(self.sweep != 0)
            else xp.clip(direction, min=-1.0, max=1.0)
        )
        for k, offset in enumerate((0.0, 0.5)):
            p = (phase + offset) % 1.0
            u = (p - self.stance) / (1.0 - self.stance)
            lift = xp.where((u >= 0) & moving, self.amp * xp.sin(math.pi * xp.clip(u, min=0.0, max=1.0)), 0.0)
            hip, knee, ankle, roll, yaw, aroll = self.idx[k]
            out[:, knee] += lift
            out[:, hip] -= 0.5 * lift
            out[:, ankle] -= 0.5 * lift
            if d is not None:
                # foot position along the direction: +1 ahead (touchdown) ... -1 behind (lift-off)
                s = xp.where(
                    u >= 0, -xp.cos(math.pi * xp.clip(u, min=0.0, max=1.0)), 1.0 - 2.0 * p / self.stance
                )
                s = s * moving
                pitch = -float(self.sweep[0]) * s * d[:, 0]  # + hip pitch moves the foot backward
                out[:, hip] += pitch
                out[:, ankle] -= pitch
                r = float(self.sweep[1]) * s * d[:, 1]  # + hip roll moves the foot to the left
                out[:, roll] += r
                out[:, aroll] -= r
                out[:, yaw] += float(self.sweep[2]) * s * d[:, 2]
        return out

    def direction(self, command: np.ndarray, mode: str, speed: np.ndarray) -> np.ndarray:
        """The sweep direction of a command u_t (N, >=3): the flags themselves (discrete) or the velocities
        over the sweep's reference speed (velocity), in [-1, 1]."""
        if not hasattr(command, "shape"):
            command = np.asarray(command, dtype=np.float64)
        xp = namespace(command)
        c = command[:, :3]
        if mode != "discrete":
            c = c / xp.asarray(np.asarray(speed, dtype=np.float64), dtype=c.dtype, device=array_device(c))
        return xp.clip(c, min=-1.0, max=1.0)


@dataclass
class RobotState:
    """Proprioception for n robots: base angular velocity and projected gravity in the base frame (n, 3),
    joint positions and velocities in the robot's actuated-joint order (n, J); optionally the base's odometry
    (n, 3): x, y (m) and yaw (rad) in a fixed frame, a state estimator's, which station keeping needs."""

    ang_vel: np.ndarray
    gravity: np.ndarray
    joint_pos: np.ndarray
    joint_vel: np.ndarray
    odometry: np.ndarray | None = None

    @classmethod
    def from_sim(cls, sim) -> RobotState:
        odo = np.concatenate([sim.base_pos[:, :2], sim.base_yaw[:, None]], axis=1)
        return cls(sim.base_ang_vel, sim.projected_gravity, sim.joint_pos, sim.joint_vel, odo)


class PolicyRunner:
    """Observation building and action decoding for ``policy`` (an ExportedPolicy) on robot ``robot``."""

    def __init__(self, policy, robot, num_envs: int):
        meta: dict[str, Any] = policy.meta
        self.policy, self.meta, self.robot = policy, meta, robot
        if meta["robot"] != robot.name:
            raise ConfigError(
                f"policy {policy.dir} was trained for robot '{meta['robot']}', not '{robot.name}'"
            )
        if list(meta["joint_order"]) != list(robot.actuated_joints):
            raise ConfigError(f"policy {policy.dir} has another joint order than robot '{robot.name}'")
        obs = meta["observation"]
        self.history = int(obs["history"])
        self.frame_dim = int(obs["frame_dim"])
        index = {j: i for i, j in enumerate(robot.actuated_joints)}
        self.obs_idx = np.array([index[j] for j in obs["observed_joints"]])
        self.act_idx = np.array([index[j] for j in meta["action"]["joints"]])
        self.scale = float(meta["action"]["scale"])
        self.default = np.array([meta["default_pose"][j] for j in robot.actuated_joints])
        sizes = {f["name"]: f for f in obs["frame"]}
        self.ang_scale = float(sizes["base_ang_vel"]["scale"])
        self.vel_scale = float(sizes["joint_vel"]["scale"])
        clock = sizes.get("gait_clock")
        self.gait_period = float(clock["period_s"]) if clock else 0.0
        self.gait_ref = None
        if clock and float(clock.get("reference_rad", 0.0)) > 0:
            ref = GaitReference.for_robot(
                robot,
                float(clock["reference_rad"]),
                float(clock["stance"]),
                clock.get("sweep_rad", (0, 0, 0)),
            )
            self.sweep_speed = np.asarray(clock.get("sweep_speed", CRUISE_SPEED), dtype=np.float64)
            leg_pos = {j: i for i, j in enumerate(robot.legs)}
            if [leg_pos.get(j) for j in meta["action"]["joints"]] != list(range(len(robot.legs))):
                raise ConfigError(
                    f"policy {policy.dir}: a gait reference needs the actions to be the legs in order"
                )
            self.gait_ref = ref
        self.control_dt = 1.0 / float(meta.get("control_rate_hz", 50.0))
        rec = (clock or {}).get("recovery") or {}
        self.recovery = RecoveryLatch(num_envs, float(rec.get("tilt", 0.0)), float(rec.get("rate", 0.0)),
                                      int(round(float(rec.get("hold_s", 0.0)) / self.control_dt)),
                                      capture=float(rec.get("capture", 0.0)),
                                      baseline_steps=int(round(float(rec.get("baseline_s", 0.0)) / self.control_dt)),
                                      posture=str(rec.get("baseline_posture", "any")),
                                      nominal_height=float(meta["command_space"]["nominal_height_m"]),
                                      release=float(rec.get("release_tilt", 0.0)))  # fmt: skip
        self.station = station_keeper(meta, num_envs)
        self.course = course_keeper(meta, num_envs)
        self.stepping = np.zeros(num_envs, dtype=bool)
        expect = 4 + (2 if clock else 0) + 6 + 2 * len(self.obs_idx) + len(self.act_idx)
        if expect != self.frame_dim:
            raise ConfigError(
                f"policy sidecar {policy.dir}: frame layout does not add up ({expect} != {self.frame_dim})"
            )
        self.mode = meta["command_space"]["mode"]
        self.n = num_envs
        self.station_offset: StationOffset | None = None
        for block in obs.get("extra", []):
            if block.get("name") != "station_offset":
                raise ConfigError(
                    f"policy sidecar {policy.dir}: unknown observation block '{block.get('name')}'"
                )
            self.station_offset = StationOffset(num_envs, block, meta["command_space"], self.control_dt)
        extra = 3 if self.station_offset is not None else 0
        if self.history * self.frame_dim + extra != int(obs["dim"]):
            raise ConfigError(
                f"policy sidecar {policy.dir}: observation blocks do not add up to {obs['dim']}"
            )
        self.prev_action = np.zeros((num_envs, len(self.act_idx)))
        self.phase = np.zeros(num_envs)
        self.hist = np.zeros((num_envs, self.history, self.frame_dim), dtype=np.float32)
        self._fresh = np.ones(num_envs, dtype=bool)

    def reset(self, ids: np.ndarray | None = None) -> None:
        ids = np.arange(self.n) if ids is None else ids
        self.prev_action[ids] = 0.0
        self.phase[ids] = 0.0
        self._fresh[ids] = True
        self.recovery.reset(ids)
        for keeper in (self.station, self.course, self.station_offset):
            if keeper is not None:
                keeper.reset(ids)
        self.stepping[ids] = False

    def frame(self, state: RobotState, command: np.ndarray) -> np.ndarray:
        """One observation frame (n, F); ``command`` (n, 4) is u_t in the sidecar's command fields."""
        jo = self.obs_idx
        parts = [command]
        if self.gait_period > 0:  # the training env's clock: sin, cos of the stride phase, zeros while still
            ang = 2 * np.pi * self.phase[:, None]
            parts.append(np.concatenate([np.sin(ang), np.cos(ang)], axis=1) * self.stepping[:, None])
        return np.concatenate(
            [
                *parts,
                state.ang_vel * self.ang_scale,
                state.gravity,
                state.joint_pos[:, jo] - self.default[jo],
                state.joint_vel[:, jo] * self.vel_scale,
                self.prev_action,
            ],
            axis=1,
        ).astype(np.float32)

    def observe(self, state: RobotState, command: np.ndarray, given: np.ndarray | None = None) -> np.ndarray:
        """The policy's input (n, dim) for ``command`` (the one executed); ``given`` is the operator's, before
        station or course keeping changed it (the station offset's reference), ``command`` when None."""
        extra = None
        if self.station_offset is not None:
            if state.odometry is None:
                raise ConfigError(
                    f"policy {self.policy.dir} observes its station offset: the robot state needs odometry"
                )
            extra = self.station_offset(
                command if given is None else given, np.asarray(state.odometry, dtype=np.float64)
            )
        if self.gait_period > 0:
            self.phase = (self.phase + self.control_dt / self.gait_period) % 1.0
            self.stepping = moving(command, self.mode) | self.recovery.update(
                state.gravity, state.ang_vel, command[:, 3]
            )
        f = self.frame(state, command)
        self.hist[:, 1:] = self.hist[:, :-1]
        self.hist[:, 0] = f
        if self._fresh.any():
            self.hist[self._fresh] = f[self._fresh][:, None, :]
            self._fresh[:] = False
        flat = self.hist.reshape(self.n, -1)
        return flat if extra is None else np.concatenate([flat, extra.astype(np.float32)], axis=1)

    def act(
        self, state: RobotState, command: np.ndarray, targets: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """Write leg targets into ``targets`` (n, J); returns (targets, finite (n,) bool per env). With odometry
        in ``state``, the sidecar's station keeping walks a zero command back to its anchor and its course
        keeping steers a moving one."""
        given = command
        if state.odometry is not None and (self.station is not None or self.course is not None):
            odometry = np.asarray(state.odometry, dtype=np.float64)
            if self.course is not None:  # a moving command steered; a zero one passes through
                command = self.course.update(given, odometry)
            if self.station is not None:  # a zero command walked back; a moving one passes through
                command = np.where(moving(given, self.mode)[:, None], command,
                                   self.station.update(given, odometry, np.asarray(self.recovery.left) > 0))  # fmt: skip
        obs = self.observe(state, command, given)
        a = np.asarray(self.policy.act(obs), dtype=np.float64)
        ok: np.ndarray = np.asarray(np.isfinite(a).all(axis=1))
        a = np.where(ok[:, None], a, 0.0)
        self.prev_action[:] = a
        targets[:, self.act_idx] = self.default[self.act_idx] + self.scale * a
        if self.gait_ref is not None:
            direction = self.gait_ref.direction(command, self.mode, self.sweep_speed)
            direction = self.recovery.steer(direction)
            if self.course is not None:  # a long walk's own sweep (engaged only where odometry steered it)
                direction = np.where(
                    self.course.engaged[:, None], direction * self.course.engaged_sweep, direction
                )
            targets[:, self.act_idx] += self.gait_ref(self.phase, self.stepping, direction)
        return targets, ok
