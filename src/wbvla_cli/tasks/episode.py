"""One closed-loop episode: a policy at 10 Hz, an executor at 50 Hz, the physics at the robot's timestep.

The protocol of the paper's App. B.3: the subgoals are judged in order; a subgoal succeeds when its
predicate holds for ``hold_s`` (0.3 s) after the previous one succeeded, and when one fails (time limit,
a fall, a policy failure) every later one counts as failed. A subgoal's duration is measured from the
previous subgoal's success (the first from the instruction, t = 0), in simulated seconds.

A task policy maps a :class:`~wbvla_cli.contracts.RobotObservation` (head RGB, proprioception, instruction,
time: nothing privileged) to a :class:`~wbvla_cli.contracts.WholeBodyAction`; only the scripted
teleoperator (``privileged = True``) gets a :class:`~wbvla_cli.contracts.PrivilegedObservation` with the
simulator in it. An action that is not finite, or lies outside the ranges of :func:`check_action`, ends the
episode with that reason recorded; the evaluation goes on with the next episode.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from wbvla_cli.contracts import (
    CONTROL_DT,
    VLA_RATE_HZ,
    EpisodeStart,
    PrivilegedObservation,
    Proprioception,
    RobotObservation,
    WholeBodyAction,
)
from wbvla_cli.tasks.executors import MAX_DROP
from wbvla_cli.tasks.world import TaskWorld

POLICY_HZ = VLA_RATE_HZ
ARM_TOLERANCE = 0.1  # rad beyond a joint limit that a target may lie before it counts as out of range


@dataclass
class EpisodeResult:
    task: str
    variant: str
    seed: int
    episode: int
    subgoals: dict[str, dict[str, Any]]  # name -> {"success": bool, "duration_s": float | None}
    success: bool
    reason: str  # "" on success, else why the first failed subgoal failed
    sim_seconds: float
    steps: int
    instruction: str
    info: dict[str, Any] = field(default_factory=dict)

    def to_json(self) -> dict[str, Any]:
        return {
            "task": self.task, "variant": self.variant, "seed": self.seed, "episode": self.episode,
            "success": self.success, "reason": self.reason, "subgoals": self.subgoals,
            "sim_seconds": round(self.sim_seconds, 3), "steps": self.steps, "instruction": self.instruction,
        }  # fmt: skip


def check_action(
    world: TaskWorld, arm: np.ndarray, grip: np.ndarray, cmd: np.ndarray, max_drop: float
) -> str:
    """'' when the action is valid, else a one-line reason."""
    arm, grip, cmd = (np.asarray(a, dtype=np.float64).ravel() for a in (arm, grip, cmd))
    n_arm = world.arms.stop - world.arms.start
    if arm.shape != (n_arm,) or grip.shape != (2,) or cmd.shape != (4,):
        return f"action of shape arm {arm.shape}, gripper {grip.shape}, command {cmd.shape}; expected ({n_arm},), (2,), (4,)"
    if not (np.isfinite(arm).all() and np.isfinite(grip).all() and np.isfinite(cmd).all()):
        return "the policy output a non-finite action (NaN or inf)"
    lo, hi = world.q_lower[world.arms], world.q_upper[world.arms]
    bad = np.flatnonzero((arm < lo - ARM_TOLERANCE) | (arm > hi + ARM_TOLERANCE))
    if len(bad):
        j = world.robot.arms[bad[0]]
        return f"arm target out of range: {j} = {arm[bad[0]]:.3f} rad, limits [{lo[bad[0]]:.2f}, {hi[bad[0]]:.2f}]"
    if (grip < -0.01).any() or (grip > 1.01).any():
        return f"gripper closure out of [0, 1]: {grip.round(3).tolist()}"
    if (np.abs(cmd[:3]) > 1.0 + 1e-6).any():
        return f"locomotion flags out of [-1, 1]: {cmd[:3].round(3).tolist()}"
    h_lo, h_hi = world.h_nom - max_drop - 0.01, world.h_nom + 0.01
    if not h_lo <= cmd[3] <= h_hi:
        return f"stance height h* = {cmd[3]:.3f} m outside [{h_lo:.3f}, {h_hi:.3f}]"
    return ""


def _executable(arm, grip, cmd) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A checked action as the executor takes it: float64 vectors, the flags rounded to -1, 0, 1."""
    arm, grip, cmd = (np.array(a, dtype=np.float64).ravel() for a in (arm, grip, cmd))
    cmd[:3] = np.round(cmd[:3])
    return arm, grip, cmd


Recorder = Callable[[RobotObservation, np.ndarray, np.ndarray, np.ndarray, np.ndarray], None]


def episode_start(world: TaskWorld, image_size: int) -> EpisodeStart:
    """What a robot's policy is told at the start of an episode."""
    return EpisodeStart(
        instruction=world.layout.instruction, robot=world.robot.name, arm_joints=tuple(world.robot.arms),
        arm_default=world.default[world.arms].copy(), arm_lower=world.q_lower[world.arms].copy(),
        arm_upper=world.q_upper[world.arms].copy(), stance_height=float(world.h_nom), image_size=image_size,
    )  # fmt: skip


def observe(world: TaskWorld, image: np.ndarray | None) -> RobotObservation:
    proprio = Proprioception(world.joint_pos.copy(), world.joint_vel.copy(), world.base_quat.copy(),
                             float(world.base_pos[2]))  # fmt: skip
    return RobotObservation(world.time, image, proprio, world.layout.instruction)


class Reach:
    """What the hands did with the graspable objects over an episode, to tell why a subgoal timed out: the
    closest any hand came to one of its grasp points, and whether a grasp ever held (paper App. failure
    statistics: a missed grasp is not a path that never got there)."""

    def __init__(self, world: TaskWorld):
        self.pairs = list(world.weld_names)
        self.closest = math.inf
        self.held = False

    def update(self, world: TaskWorld) -> None:
        for hand, obj in self.pairs:
            d = float(np.linalg.norm(world.hand_pos(hand) - world.grasp_point(obj, hand)))
            self.closest = min(self.closest, d)
        self.held = self.held or any(bool(world.data.eq_active[e]) for e in world.weld_id.values())

    def diagnosis(self, radius: float) -> str:
        """'kind: detail' for a timed-out subgoal ('' when the task has nothing to grasp)."""
        if not self.pairs:
            return ""
        if self.held:
            return "held, not completed: a grasp held at some point"
        if self.closest <= 2 * radius:
            return f"missed grasp: a hand came within {self.closest:.2f} m of a grasp point, no grasp held"
        return f"never reached: the closest a hand came to a grasp point was {self.closest:.2f} m"


def run_episode(
    task,
    world: TaskWorld,
    policy,
    executor,
    *,
    variant: str,
    seed: int,
    episode: int,
    image_size: int = 0,
    recorder: Recorder | None = None,
    video: Callable[[TaskWorld], None] | None = None,
    hold_s: float = 0.3,
    max_drop: float = MAX_DROP,
    perturb: Callable[[np.ndarray, np.ndarray], np.ndarray] | None = None,
    perturb_command: Callable[[np.ndarray], np.ndarray] | None = None,
    executed: Callable[[], WholeBodyAction | None] | None = None,
) -> EpisodeResult:
    """Run one episode to success, failure or the layout's time limit. ``perturb`` (arm targets -> arm
    targets, gripper closures -> arm targets) and ``perturb_command`` (locomotion command -> command) change
    what is executed after the action is recorded: demonstrations with injected noise, whose labels are the
    operator's corrections (DART). ``executed`` gives, after each recorded action, the action executed in its
    place (DAgger: a learner's, :mod:`wbvla_cli.tasks.dagger`); one outside the action ranges is not executed
    and the recorded one is."""
    executor.reset(world)
    privileged = bool(getattr(policy, "privileged", False))
    if privileged:
        policy.reset_privileged(world, executor)
    else:
        policy.reset(episode_start(world, image_size))
    inner = max(1, int(round(1.0 / POLICY_HZ / CONTROL_DT)))  # 50 Hz executor steps per policy step
    names = task.subgoals
    done: list[float | None] = [None, None]
    since: float | None = None
    reason = ""
    steps = 0
    flags = np.zeros(2, dtype=bool)
    limit = world.layout.max_seconds
    reach = Reach(world)
    while world.time < limit and reason == "" and done[-1] is None:
        img = world.head_frame(image_size) if image_size and (policy.needs_image or recorder) else None
        obs = observe(world, img)
        try:
            action = WholeBodyAction.coerce(
                policy.act(PrivilegedObservation(obs, world) if privileged else obs)
            )
            arm, grip, cmd = action.arm, action.gripper, action.command
        except Exception as e:  # a policy's own failure fails its episode, not the evaluation
            reason = f"the policy raised {type(e).__name__}: {e}"
            break
        reason = check_action(world, arm, grip, cmd, max_drop)
        if reason:
            break
        arm, grip, cmd = _executable(arm, grip, cmd)
        if recorder is not None:
            recorder(obs, arm, grip, cmd, flags.copy())
        if video is not None:
            video(world)
        if executed is not None and (alt := executed()) is not None:
            if check_action(world, alt.arm, alt.gripper, alt.command, max_drop) == "":
                arm, grip, cmd = _executable(alt.arm, alt.gripper, alt.command)
        if perturb is not None:
            arm = np.clip(perturb(arm, grip), world.q_lower[world.arms], world.q_upper[world.arms])
        if perturb_command is not None:
            cmd = perturb_command(cmd)
        world.set_upper_body(arm, grip)
        for _ in range(inner):
            executor.step(cmd)
            world.update_grasps()
            if not world.finite():
                reason = "the simulation diverged (NaN state)"
                break
            if world.fallen():
                reason = "the robot fell"
                break
            k = 0 if done[0] is None else 1
            if task.check(world)[k]:
                since = world.time if since is None else since
                if world.time - since >= hold_s - 1e-9:
                    done[k] = since
                    flags[k] = True
                    since = None
                    if k == 1:
                        break
            else:
                since = None
        reach.update(world)
        steps += 1
    if reason == "" and done[-1] is None:
        pending = names[0] if done[0] is None else names[1]
        why = reach.diagnosis(world.grasp_radius)
        reason = f"time limit ({limit:.0f} s) reached before {pending}" + (f": {why}" if why else "")
    subgoals: dict[str, dict[str, Any]] = {}
    prev = 0.0  # the instruction is issued at t = 0
    for name, t in zip(names, done, strict=True):
        if t is not None and (name == names[0] or subgoals[names[0]]["success"]):
            subgoals[name] = {"success": True, "duration_s": round(t - prev, 3)}
            prev = t
        else:
            subgoals[name] = {"success": False, "duration_s": None}
    return EpisodeResult(
        task=task.name, variant=variant, seed=seed, episode=episode, subgoals=subgoals,
        success=all(s["success"] for s in subgoals.values()), reason=reason, sim_seconds=world.time,
        steps=steps, instruction=world.layout.instruction,
    )  # fmt: skip
