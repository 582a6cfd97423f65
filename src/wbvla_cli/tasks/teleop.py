"""The scripted teleoperator: the VR-plus-joystick operator of the paper's data collection, as a program.

Like the human operator it sees the scene (it reads object poses from the world) and closes the loop at
the policy rate (10 Hz):

- **arms** (the VR half): hand-site targets in the world, moved along straight lines, turned into arm
  joint targets by differential inverse kinematics on MuJoCo's site Jacobians (damped least squares with a
  null-space pull toward the default posture). The joint targets integrate the measured task-space error,
  so PD sag under a load is corrected the way an operator corrects it by watching the hands;
- **locomotion** (the joystick half): the discrete LMO command (s_x, s_y, s_psi, h*). A flag stays on
  while the remaining distance (or angle) exceeds what the shaped reference still covers after release.

A task's script is a list of phases (:class:`Reach`, :class:`Grip`, :class:`Walk`, :class:`Stance`,
:class:`Wait`) run in order; each phase ends on its own condition or its timeout.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field

import mujoco
import numpy as np

from wbvla_cli.contracts import MAX_SQUAT_DROP, VLA_RATE_HZ, PrivilegedObservation, WholeBodyAction
from wbvla_cli.tasks.world import HANDS, TaskWorld

# a reach whose hands have come no closer than this (m) in STALL_S seconds has stopped (Reach.stall_s)
STALL_GAIN_M = 0.002
STALL_S = 1.0

Vec = np.ndarray
Goal = Callable[..., Vec]  # world -> a world point


class ArmIK:
    """Closed-loop differential IK for both hands' grasp sites over their 7 arm joints each."""

    def __init__(self, world: TaskWorld, gain: float = 0.5, damping: float = 0.04, posture_gain: float = 0.05,
                 max_step: float = 0.12, windup: float = 0.35):  # fmt: skip
        self.world = world
        m, robot = world.model, world.robot
        arms = list(robot.arms)
        n = len(arms) // 2
        self.slices = {h: slice(k * n, (k + 1) * n) for k, h in enumerate(HANDS)}
        self.dofs = {h: np.array([m.jnt_dofadr[m.joint(j).id] for j in arms[self.slices[h]]]) for h in HANDS}
        arm_sl = robot.group_slice("arms")
        self.lo, self.hi = world.q_lower[arm_sl], world.q_upper[arm_sl]
        self.nominal = world.default[arm_sl].copy()
        self.q_cmd = world.targets[arm_sl].copy()
        self.gain, self.damping, self.posture_gain = gain, damping, posture_gain
        self.max_step, self.windup = max_step, windup
        self._jac = np.zeros((3, m.nv))
        self._jacr = np.zeros((3, m.nv))
        self.hold: dict[str, np.ndarray] = {}  # hand -> site orientation (3x3) kept while carrying
        self.orient_weight = 0.3  # metres per radian: how much an orientation error counts

    def hold_orientation(self, hands: Sequence[str]) -> None:
        """Keep these hands' current orientation (a held object then does not swing); others are free."""
        w = self.world
        self.hold = {h: w.data.site_xmat[w.hand_site[h]].reshape(3, 3).copy() for h in hands}

    def step(self, goals: dict[str, Vec]) -> None:
        w = self.world
        q_now = w.joint_pos[w.arms]
        for hand, goal in goals.items():
            sl = self.slices[hand]
            e = np.asarray(goal) - w.hand_pos(hand)
            mujoco.mj_jacSite(w.model, w.data, self._jac, self._jacr, w.hand_site[hand])
            J = self._jac[:, self.dofs[hand]]
            if hand in self.hold:
                r_now = w.data.site_xmat[w.hand_site[hand]].reshape(3, 3)
                r_err = self.hold[hand] @ r_now.T
                quat = np.zeros(4)
                mujoco.mju_mat2Quat(quat, r_err.ravel())
                axis_angle = np.zeros(3)
                mujoco.mju_quat2Vel(axis_angle, quat, 1.0)
                e = np.concatenate([e, self.orient_weight * axis_angle])
                J = np.vstack([J, self.orient_weight * self._jacr[:, self.dofs[hand]]])
            JJt = J @ J.T + self.damping**2 * np.eye(len(e))
            dq = J.T @ np.linalg.solve(JJt, self.gain * e)
            N = np.eye(J.shape[1]) - J.T @ np.linalg.solve(JJt, J)
            dq += N @ (self.posture_gain * (self.nominal[sl] - self.q_cmd[sl]))
            peak = np.abs(dq).max()
            if peak > self.max_step:
                dq *= self.max_step / peak
            q = np.clip(self.q_cmd[sl] + dq, self.lo[sl], self.hi[sl])
            self.q_cmd[sl] = np.clip(q, q_now[sl] - self.windup, q_now[sl] + self.windup)


@dataclass
class TeleopState:
    """What the operator is commanding right now."""

    arm_targets: Vec
    closure: Vec
    command: Vec  # s_x, s_y, s_psi, h*


class Phase:
    timeout: float = 8.0

    def start(self, op: ScriptedTeleop) -> None:
        self.t0 = op.world.time

    def step(self, op: ScriptedTeleop) -> bool:
        """Advance one policy step; True when the phase is over."""
        raise NotImplementedError

    def timed_out(self, op: ScriptedTeleop) -> bool:
        return op.world.time - self.t0 > self.timeout


@dataclass
class Reach(Phase):
    """Move hand sites to goals along straight lines (speed m/s), then hold until within tol, or until
    ``until(world)`` holds (a hand already at its handle is closed there, not pushed on to the goal).

    An operator watching does not wait out the time-out on a reach that has stopped: once the straight lines
    are run, the phase also ends when the hands have come no closer (by ``STALL_GAIN_M``) for ``stall_s``
    seconds (a controller that squats short of h* leaves the hands short of a low goal). 0: wait."""

    goals: Mapping[str, Goal]
    speed: float = 0.25
    tol: float = 0.012
    timeout: float = 6.0
    keep_orientation: bool = False
    until: Callable[[TaskWorld], bool] | None = None
    stall_s: float = STALL_S

    def start(self, op: ScriptedTeleop) -> None:
        super().start(op)
        w = op.world
        if not self.keep_orientation:
            op.ik.hold = {}
        self.p0 = {h: w.hand_pos(h) for h in self.goals}
        self.p1 = {h: np.asarray(g(w), dtype=np.float64) for h, g in self.goals.items()}
        dist = max(float(np.linalg.norm(self.p1[h] - self.p0[h])) for h in self.goals)
        self.duration = max(dist / self.speed, 0.2)
        self.best, self.best_t = math.inf, self.t0

    def step(self, op: ScriptedTeleop) -> bool:
        w = op.world
        s = min((w.time - self.t0 + 0.1) / self.duration, 1.0)
        s = s * s * (3 - 2 * s)
        op.ik.step({h: self.p0[h] + s * (self.p1[h] - self.p0[h]) for h in self.goals})
        err = max(float(np.linalg.norm(w.hand_pos(h) - self.p1[h])) for h in self.goals)
        done = s >= 1.0 and err < self.tol
        if s < 1.0 or err < self.best - STALL_GAIN_M:
            self.best, self.best_t = min(err, self.best), w.time
        stalled = self.stall_s > 0 and s >= 1.0 and w.time - self.best_t > self.stall_s
        return done or stalled or self.timed_out(op) or (self.until is not None and self.until(w))


@dataclass
class Grip(Phase):
    """Set gripper closures (hand -> 0 open .. 1 closed) and wait for the fingers."""

    closure: dict[str, float]
    wait: float = 0.5
    hold: bool = True  # keep servoing the hands where they are

    def start(self, op: ScriptedTeleop) -> None:
        super().start(op)
        self.hold_at = {h: op.world.hand_pos(h) for h in self.closure}

    def step(self, op: ScriptedTeleop) -> bool:
        for h, c in self.closure.items():
            op.state.closure[HANDS.index(h)] = c
        if self.hold:
            op.ik.step(self.hold_at)
        return op.world.time - self.t0 >= self.wait


AXES = {"x": 0, "y": 1, "yaw": 2}


@dataclass
class Walk(Phase):
    """Drive one axis (x, y or yaw) until ``error(world)`` (signed, heading frame) is within tol.

    An operator watching the robot also holds the other axes: ``keep`` maps an axis to (error, tol), and
    ``keep_heading`` holds the heading the phase started with (within ``heading_tol``). When a kept error
    leaves twice its tol the operator corrects it first, one flag at a time as the LMO interface takes them,
    until it is back within tol, then resumes the walk; ``keep_line`` holds the base on the line it started on.
    A correction that has not got there after ``max_correct_s`` is dropped for the rest of the phase. A controller that drifts or turns away while walking
    is steered back, as a person at the joystick would; a kinematic executor never drifts, so it never
    triggers."""

    axis: str
    error: Callable[[TaskWorld], float]
    tol: float = 0.03
    coast: float = 0.05  # what the shaped reference still covers after the flag is released
    settle: float = 0.6
    timeout: float = 25.0
    max_nudges: int = 3
    keep: Mapping[str, tuple[Callable[[TaskWorld], float], float]] = field(default_factory=dict)
    keep_heading: bool = False
    heading_tol: float = 0.1  # a stepping robot's heading wobbles by about +-0.1 rad per stride
    keep_line: bool = False  # hold the base on the line it started on (x walks: lateral drift)
    line_tol: float = 0.06
    max_correct_s: float = 3.0  # a correction that does not get there in this long is given up for the phase
    steer: bool = True  # heading corrections keep the walk's flag on (see _steer); off: stop, turn, resume
    together: bool = False  # every kept axis corrected at once, beside the walk's own flag (see _together)

    def start(self, op: ScriptedTeleop) -> None:
        super().start(op)
        self.k = AXES[self.axis]
        self.still_since: float | None = None
        self.nudges = 0
        self.correcting: str | None = None
        self.correct_t0 = 0.0
        self.kept = dict(self.keep)
        self.active: dict[str, float] = {}  # together: the kept axes being corrected, since when
        yaw0, p0 = op.world.base_yaw, op.world.base_pos
        if self.keep_heading and self.axis != "yaw":
            self.kept["yaw"] = (lambda w: math.remainder(yaw0 - w.base_yaw, math.tau), self.heading_tol)
        if self.keep_line and self.axis == "x":

            def off_line(
                w: TaskWorld,
            ) -> float:  # minus the lateral offset from the start line, heading frame
                d = w.base_pos - p0
                return -float(-math.sin(yaw0) * d[0] + math.cos(yaw0) * d[1])

            self.kept["y"] = (off_line, self.line_tol)

    def _steer(self, op: ScriptedTeleop, ax: str) -> None:
        """While correcting the heading on a walk along x or y, keep the walk's own flag on (steering as one
        walks, the joystick's two axes at once) unless the walk is nearly there."""
        if not self.steer or ax != "yaw" or self.axis == "yaw":
            return
        e = float(self.error(op.world))
        if abs(e) > max(self.tol, self.coast) + 0.1:
            op.state.command[self.k] = math.copysign(1.0, e)

    def _correct(self, op: ScriptedTeleop) -> bool:
        """Command a correction of a kept axis if one is due; True while correcting."""
        w = op.world
        if self.correcting is not None:
            fn, tol = self.kept[self.correcting]
            e = float(fn(w))
            if abs(e) > tol and w.time - self.correct_t0 < self.max_correct_s:
                op.state.command[:3] = 0.0
                op.state.command[AXES[self.correcting]] = math.copysign(1.0, e)
                self._steer(op, self.correcting)
                return True
            if abs(e) > tol:  # not getting there (the axis does not move that error): stop trying
                del self.kept[self.correcting]
            self.correcting = None
        for ax, (fn, tol) in self.kept.items():
            e = float(fn(w))
            if abs(e) > 2 * tol:
                self.correcting, self.correct_t0 = ax, w.time
                self.still_since = None
                op.state.command[:3] = 0.0
                op.state.command[AXES[ax]] = math.copysign(1.0, e)
                self._steer(op, ax)
                return True
        return False

    def _together(self, op: ScriptedTeleop) -> bool:
        """Set a flag on every kept axis that is out of its band (entered at twice its tol, left within it),
        all at once, as an operator with both sticks counters a drift while the walk goes on: a robot that
        sidesteps while it turns or backs off under a load one-sided is held by the opposite side flag
        together with the walk's (x2-lmo with a bag in its right hand). True while any correction is on."""
        w = op.world
        op.state.command[:3] = 0.0
        for ax, (fn, tol) in list(self.kept.items()):
            e = float(fn(w))
            since = self.active.get(ax)
            if since is None and abs(e) > 2 * tol:
                since = self.active[ax] = w.time
            if since is None:
                continue
            if abs(e) <= tol or w.time - since >= self.max_correct_s:
                del self.active[ax]
                if abs(e) > tol:  # not getting there: stop trying for the phase
                    del self.kept[ax]
                continue
            op.state.command[AXES[ax]] = math.copysign(1.0, e)
        return bool(self.active)

    def step(self, op: ScriptedTeleop) -> bool:
        if self.timed_out(op):
            op.state.command[:3] = 0.0
            return True
        if self.together:
            busy = self._together(op)
        elif self._correct(op):
            return False
        else:
            busy = False
            op.state.command[:3] = 0.0
        e = float(self.error(op.world))
        flag = 0.0 if abs(e) <= max(self.tol, self.coast) else math.copysign(1.0, e)
        op.state.command[self.k] = flag
        if busy:
            self.still_since = None
        elif flag == 0.0 and abs(e) <= self.tol + 1e-9:
            self.still_since = self.still_since if self.still_since is not None else op.world.time
            if op.world.time - self.still_since >= self.settle:
                return True
        else:
            self.still_since = None
            if flag == 0.0 and np.linalg.norm(op.executor_speed()) < 0.02:
                # settled short of tol: nudge again; a tap covers a few cm, so after max_nudges accept
                if self.nudges >= self.max_nudges:
                    return True
                self.nudges += 1
                op.state.command[self.k] = math.copysign(1.0, e)
        return False


@dataclass
class Stance(Phase):
    """Set the stance height h* (m, pelvis) and wait until the pelvis is there.

    An operator watching a controller that stops short of the height (a squat 5 cm too shallow leaves a box
    out of reach) asks for more: after ``settle_s`` the command integrates the remaining error (gain
    ``ki`` per second), within the command's range [h_nom - MAX_SQUAT_DROP, h_nom]. A kinematic executor reaches
    the height exactly, so it never triggers."""

    height: Callable[[TaskWorld], float]
    tol: float = 0.01
    timeout: float = 3.0
    settle_s: float = 1.0
    ki: float = 1.5

    def start(self, op: ScriptedTeleop) -> None:
        super().start(op)
        self.h = float(self.height(op.world))
        self.cmd = self.h

    def step(self, op: ScriptedTeleop) -> bool:
        w = op.world
        err = w.base_pos[2] - self.h
        if w.time - self.t0 > self.settle_s and abs(err) >= self.tol:
            self.cmd = float(
                np.clip(self.cmd - self.ki * err / VLA_RATE_HZ, w.h_nom - MAX_SQUAT_DROP, w.h_nom)
            )
        op.state.command[3] = self.cmd
        return abs(err) < self.tol or self.timed_out(op)


@dataclass
class Wait(Phase):
    seconds: float = 0.5

    def step(self, op: ScriptedTeleop) -> bool:
        return op.world.time - self.t0 >= self.seconds


@dataclass
class Carry(Phase):
    """Move hands by one world offset (together, so a bimanual grasp stays rigid); ``offset`` may be a
    function of the world evaluated when the phase starts. With ``until`` the phase also ends as soon as
    ``until(world)`` holds (e.g. a held object already where it is to be let go)."""

    offset: Sequence[float] | Callable[[TaskWorld], Sequence[float]]
    hands: tuple[str, ...] = HANDS
    speed: float = 0.2
    tol: float = 0.02
    timeout: float = 5.0
    until: Callable[[TaskWorld], bool] | None = None
    _reach: Reach | None = field(default=None, repr=False)

    def start(self, op: ScriptedTeleop) -> None:
        super().start(op)
        off = np.asarray(self.offset(op.world) if callable(self.offset) else self.offset, dtype=np.float64)
        goals = {h: (lambda w, h=h, p=op.world.hand_pos(h) + off: p) for h in self.hands}
        op.ik.hold_orientation(self.hands)
        self._reach = Reach(
            goals, speed=self.speed, tol=self.tol, timeout=self.timeout, keep_orientation=True
        )
        self._reach.start(op)

    def step(self, op: ScriptedTeleop) -> bool:
        assert self._reach is not None
        return (self.until is not None and self.until(op.world)) or self._reach.step(op)


class RunOn:
    """A signed lateral error (heading frame, m) less the robot's run-on: its lateral speed over the last 0.4 s
    times ``seconds``. The operator lets go of the stick when the robot will coast to the goal; with a
    ``direction`` (+1 left, -1 right) it only ever asks for steps that way, zero otherwise (pick-place: x2-lmo
    will not step left with the bag held out in its right hand, so it is not asked to; the arm reaches what is
    left). A :class:`Walk`'s ``error``."""

    def __init__(self, error: Callable[[TaskWorld], float], seconds: float = 0.6, direction: float = 0.0):
        self.error, self.seconds, self.direction = error, seconds, direction
        self.hist: list[tuple[float, np.ndarray]] = []

    def __call__(self, w: TaskWorld) -> float:
        self.hist = [(t, p) for t, p in self.hist if w.time - t <= 0.4] + [(w.time, w.base_pos[:2])]
        (t0, p0), (t1, p1) = self.hist[0], self.hist[-1]
        v = (p1 - p0) / (t1 - t0) if t1 - t0 > 0.15 else np.zeros(2)
        vy = -math.sin(w.base_yaw) * v[0] + math.cos(w.base_yaw) * v[1]
        e = float(self.error(w)) - self.seconds * vy
        return 0.0 if self.direction and e * self.direction <= 0.0 else e  # coasting gets there: let go


class ScriptedTeleop:
    """A policy (10 Hz) that runs a task's script on the privileged world state."""

    name = "scripted"
    needs_image = False
    privileged = True  # it reads the simulator: object poses, the layout

    def __init__(self, task):
        self.task = task

    def reset_privileged(self, world: TaskWorld, executor) -> None:
        self.world, self.executor = world, executor
        self.ik = ArmIK(world)
        self.state = TeleopState(
            arm_targets=self.ik.q_cmd, closure=np.zeros(2), command=np.array([0.0, 0.0, 0.0, world.h_nom])
        )
        self.phases = list(self.task.script(world))
        self.index = -1
        self._next()

    def _next(self) -> None:
        self.index += 1
        if self.index < len(self.phases):
            self.phases[self.index].start(self)

    def executor_speed(self) -> np.ndarray:
        return np.asarray(getattr(self.executor, "v_ref", np.zeros(3)))

    @property
    def finished(self) -> bool:
        return self.index >= len(self.phases)

    def walking(self) -> bool:
        """Whether the phase under way walks the robot (a :class:`Walk`), not a reach, grasp or stance."""
        return not self.finished and isinstance(self.phases[self.index], Walk)

    def act(self, obs: PrivilegedObservation) -> WholeBodyAction:
        if not self.finished and self.phases[self.index].step(self):
            self.state.command[:3] = 0.0
            self._next()
        s = self.state
        return WholeBodyAction(self.ik.q_cmd.copy(), s.closure.copy(), s.command.copy())
