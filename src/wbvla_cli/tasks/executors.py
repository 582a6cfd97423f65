"""Locomotion executors: what turns the command u = (s_x, s_y, s_psi, h*) into base and leg motion.

Both run at 50 Hz (the LMO control rate) inside the policy's slower step, and both leave the arms, waist
and grippers to the PD actuators of :class:`~wbvla_cli.tasks.world.TaskWorld`.

- ``kinematic``: the ideal executor. The command is shaped exactly as the LMO interface shapes it
  (:class:`~wbvla_cli.lmo.commands.ReferenceShaper`: smoothed flags, cruise speeds, a rate-limited stance
  height), and the pelvis follows the shaped reference: planar velocity and yaw rate integrated in the
  heading frame, pelvis height h_ref, legs at the squat posture solved for that height (feet flat, CoM over
  the feet). No balance is needed: the base and legs are written before every physics substep, and their
  collision geoms are switched off (a prescribed body cannot react to a contact; its contact forces would
  only leak into the arms through the floating base's inertia).
- ``lmo:RUN``: a trained controller (a ``train-lmo`` run, an export directory or a ``policy.json``) on
  the full physics: the LMO policy sets the leg PD targets from proprioception and the command.
"""

from __future__ import annotations

import math

import mujoco
import numpy as np

from wbvla_cli.contracts import CONTROL_DT, CRUISE_SPEED, MAX_SQUAT_DROP
from wbvla_cli.errors import ConfigError
from wbvla_cli.lmo.commands import ReferenceShaper, ShapingConfig
from wbvla_cli.lmo.runtime import RobotState
from wbvla_cli.robots.posture import squat_pose

MAX_DROP = MAX_SQUAT_DROP
CRUISE = CRUISE_SPEED  # m/s, m/s, rad/s: the LMO Stage II and eval-sim speeds

_SQUAT_CACHE: dict[str, tuple[np.ndarray, np.ndarray]] = {}


def _squat_table(world, n: int = 16) -> tuple[np.ndarray, np.ndarray]:
    """Leg joint vectors for drops 0..MAX_DROP (n, L), cached per robot."""
    key = world.robot.name
    if key not in _SQUAT_CACHE:
        legs = world.robot.group_slice("legs")
        drops = np.linspace(0.0, MAX_DROP, n)
        poses = np.stack(
            [world.default[legs] if d == 0 else squat_pose(world.scene, float(d))[legs] for d in drops]
        )
        _SQUAT_CACHE[key] = (drops, poses)
    return _SQUAT_CACHE[key]


class KinematicExecutor:
    name = "kinematic"

    def __init__(self, cruise: tuple[float, float, float] = CRUISE, shaping: ShapingConfig = ShapingConfig()):
        self.cruise = np.asarray(cruise, dtype=np.float64)
        self.shaping = shaping

    def reset(self, world) -> None:
        self.world = world
        self.decimation = max(1, int(round(CONTROL_DT / world.dt)))
        self.shaper = ReferenceShaper(1, self.shaping, self.decimation * world.dt)
        self.drops, self.poses = _squat_table(world)
        self.legs = world.robot.group_slice("legs")
        m = world.model
        lower = {world.scene.pelvis_id} | {int(m.jnt_bodyid[m.joint(j).id]) for j in world.robot.legs}
        for g in range(m.ngeom):
            if int(m.geom_bodyid[g]) in lower:
                m.geom_contype[g] = 0
                m.geom_conaffinity[g] = 0
        p = world.base_pos
        self.place(float(p[0]), float(p[1]), world.base_yaw, world.h_nom)

    def place(self, x: float, y: float, yaw: float, h: float) -> None:
        """Put the robot at rest at (x, y, yaw) with the pelvis at ``h`` (clipped to the squat range); the
        reference shaper restarts there. The episode's start (reset), or a pose to render (finetune/views.py):
        not a walk."""
        w = self.world
        self.x, self.y, self.yaw = float(x), float(y), float(yaw)
        self.h_ref = float(np.clip(h, w.h_nom - MAX_DROP, w.h_nom))
        self.shaper.reset(np.array([0]), np.array([self.h_ref]))
        self.v_ref = np.zeros(3)
        self._write(self._legs_at(self.h_ref), np.zeros(3), 0.0, np.zeros(self.poses.shape[1]))
        w.data.qvel[:] = 0.0
        mujoco.mj_forward(w.model, w.data)

    def _legs_at(self, h: float) -> np.ndarray:
        drop = float(np.clip(self.world.h_nom - h, 0.0, MAX_DROP))
        return np.array([np.interp(drop, self.drops, self.poses[:, j]) for j in range(self.poses.shape[1])])

    def _write(self, legs: np.ndarray, v_world: np.ndarray, wz: float, leg_vel: np.ndarray) -> None:
        w, sc = self.world, self.world.scene
        d = w.data
        b, bd = sc.base_qpos_adr, sc.base_dof_adr
        d.qpos[b : b + 3] = [self.x, self.y, self.h_ref]
        d.qpos[b + 3 : b + 7] = [math.cos(self.yaw / 2), 0.0, 0.0, math.sin(self.yaw / 2)]
        d.qvel[bd : bd + 3] = v_world
        d.qvel[bd + 3 : bd + 6] = [0.0, 0.0, wz]
        d.qpos[sc.qpos_adr[self.legs]] = legs
        d.qvel[sc.dof_adr[self.legs]] = leg_vel
        w.targets[self.legs] = legs

    def step(self, u: np.ndarray) -> None:
        w = self.world
        h_star = float(np.clip(u[3], w.h_nom - MAX_DROP, w.h_nom))
        v_ref, h_ref = self.shaper.step(
            np.asarray(u[:3], dtype=np.float64)[None], self.cruise[None], np.array([h_star])
        )
        self.v_ref = v_ref[0]
        vx, vy, wz = self.v_ref
        h0, h1 = self.h_ref, float(h_ref[0])
        legs_prev = self._legs_at(h0)
        for i in range(self.decimation):
            c, s = math.cos(self.yaw), math.sin(self.yaw)
            v_world = np.array([c * vx - s * vy, s * vx + c * vy, (h1 - h0) / (self.decimation * w.dt)])
            self.x += v_world[0] * w.dt
            self.y += v_world[1] * w.dt
            self.yaw += wz * w.dt
            self.h_ref = h0 + (h1 - h0) * (i + 1) / self.decimation
            legs = self._legs_at(self.h_ref)
            self._write(legs, v_world, wz, (legs - legs_prev) / w.dt)
            legs_prev = legs
            w.physics_step()
        self._write(legs_prev, v_world, wz, np.zeros_like(legs_prev))
        mujoco.mj_forward(w.model, w.data)


class LmoExecutor:
    """A trained LMO (or velocity) controller from ``train-lmo`` on the full physics."""

    def __init__(self, spec: str, robot):
        from wbvla_cli.lmo import controllers as P

        try:
            kind, path = P.resolve(spec)
        except ConfigError as e:
            raise ConfigError(f"--executor lmo:{spec}: {str(e).removeprefix(f'--policy {spec}: ')}") from None
        if kind != "exported":
            raise ConfigError(f"--executor lmo:{spec}: not a train-lmo run, export directory or policy.json")
        assert path is not None
        self.ctl = P.ExportedController(path, robot, 1)
        from wbvla_cli import reference_controllers as shipped

        self.name = f"lmo:{spec}" if spec in shipped.SHIPPED else f"lmo:{self.ctl.name}"
        self.path = path
        # checked here, before any run directory exists: the task world steps at the robot's timestep
        self.decimation = max(1, int(round(CONTROL_DT / robot.timestep)))
        if abs(self.ctl.physics_dt - robot.timestep) > 1e-12 or self.ctl.decimation != self.decimation:
            raise ConfigError(
                f"--executor lmo:{path}: trained at {self.ctl.physics_dt} s x {self.ctl.decimation}, "
                f"the task simulator runs {robot.timestep} s x {self.decimation}"
            )

    def reset(self, world) -> None:
        self.world = world
        self.ctl.reset()
        self.legs = world.robot.group_slice("legs")
        self.v_ref = np.zeros(3)

    def step(self, u: np.ndarray) -> None:
        w = self.world
        h_star = float(np.clip(u[3], w.h_nom - MAX_DROP, w.h_nom))
        if self.ctl.mode == "discrete":
            cmd = np.array([[u[0], u[1], u[2], h_star]])
        else:
            cmd = np.array([[*(np.asarray(u[:3]) * self.ctl.cruise), h_star]])
        state = RobotState(
            w.base_ang_vel[None],
            w.projected_gravity[None],
            w.joint_pos[None],
            w.joint_vel[None],
            w.odometry[None],
        )
        targets = w.targets[None].copy()
        targets, ok = self.ctl.runner.act(state, cmd, targets)
        w.targets[self.legs] = targets[0, self.legs]
        for _ in range(self.decimation):
            w.physics_step()


def make(spec: str, robot):
    """'kinematic' or 'lmo:RUN' -> an executor (raises ConfigError on anything else)."""
    if spec == "kinematic":
        return KinematicExecutor()
    if spec.startswith("lmo:") and len(spec) > 4:
        return LmoExecutor(spec[4:], robot)
    from wbvla_cli.config import suggest

    raise ConfigError(
        f"unknown executor '{spec}'{suggest(spec, ('kinematic', 'lmo:RUN'))}; executors: kinematic, lmo:RUN"
    )
