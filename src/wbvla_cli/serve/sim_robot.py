"""The task suite's MuJoCo world as the robot of :class:`~wbvla_cli.serve.robot.RobotLoop` (``--sim TASK``).

Two ways in: :class:`SimRobot` runs the whole action through the task suite's executor (kinematic or an LMO
controller), as ``eval-sim`` does; :func:`lmo_robot` gives the world as :class:`WorldJoints`, the hardware
interface under the robot side's own ONNX LMO loop (:class:`~wbvla_cli.serve.lmo_robot.LmoRobot`), the code
an onboard computer runs.
"""

from __future__ import annotations

import numpy as np

from wbvla_cli.contracts import EpisodeStart, RobotObservation, WholeBodyAction


class SimRobot:
    def __init__(self, task_name: str, executor: str = "kinematic", robot: str = "x2", seed: int = 0,
                 episode: int = 0, image_size: int = 128):  # fmt: skip
        from wbvla_cli import tasks
        from wbvla_cli.robots import registry
        from wbvla_cli.tasks import executors
        from wbvla_cli.tasks.world import TaskWorld

        self.task = tasks.get(task_name)
        self.robot = registry.get(robot)
        layout = self.task.layout(np.random.default_rng([seed, episode]), "default", episode)
        self.world = TaskWorld(self.robot, layout)
        self.executor = executors.make(executor, self.robot)
        self.image_size = int(image_size)
        self.done = [False, False]
        self.fell = False

    def start(self) -> EpisodeStart:
        from wbvla_cli.tasks.episode import episode_start

        self.executor.reset(self.world)
        self.world.head_frame(self.image_size)  # the renderer's set-up, before the 50 Hz loop starts
        return episode_start(self.world, self.image_size)

    def observe(self, with_image: bool) -> RobotObservation:
        from wbvla_cli.tasks.episode import observe

        return observe(self.world, self.world.head_frame(self.image_size) if with_image else None)

    def apply(self, action: WholeBodyAction) -> None:
        cmd = np.asarray(action.command, np.float64).copy()
        cmd[:3] = np.round(cmd[:3])
        self.world.set_upper_body(np.asarray(action.arm, np.float64), np.asarray(action.gripper, np.float64))
        self.executor.step(cmd)
        self.world.update_grasps()
        self.check()

    @property
    def finished(self) -> bool:
        return self.fell or self.done[1]

    def check(self) -> None:
        """The task's subgoals and the fall rule, once per control period."""
        self.fell = self.fell or bool(self.world.fallen())
        k = 0 if not self.done[0] else 1
        if self.task.check(self.world)[k]:
            self.done[k] = True

    def close(self) -> None:
        self.world.close()


class WorldJoints:
    """A task world as a robot's joints (:class:`~wbvla_cli.serve.lmo_robot.Joints`): the encoders and the
    IMU read from the simulation; a write sets every PD target, steps the physics one control period and
    applies the grasp rule (a gripper target at least half-way to closed holds)."""

    def __init__(self, sim: SimRobot, decimation: int):
        w = sim.world
        self.sim, self.world, self.decimation = sim, w, int(decimation)
        self.lower, self.upper = w.q_lower.copy(), w.q_upper.copy()
        self.nominal_height = float(w.h_nom)
        self.instruction = w.layout.instruction

    def read(self):
        from wbvla_cli.serve.lmo_robot import JointReading

        w = self.world
        return JointReading(w.time, w.joint_pos, w.joint_vel, w.base_quat, w.base_ang_vel, w.projected_gravity,
                            float(w.base_pos[2]), w.odometry)  # fmt: skip

    def head_image(self, size: int) -> np.ndarray:
        return self.world.head_frame(size)

    def write(self, targets: np.ndarray) -> None:
        w = self.world
        t = np.asarray(targets, np.float64)
        span = w.grip_closed - w.grip_open
        closure = np.where(
            np.abs(span) > 0, (t[w.grippers] - w.grip_open) / np.where(span == 0, 1, span), 0.0
        )
        w.set_upper_body(t[w.arms], closure)
        keep = np.ones(len(t), bool)
        keep[w.arms] = keep[w.grippers] = False
        w.targets[keep] = t[keep]  # legs and waist
        for _ in range(self.decimation):
            w.physics_step()
        w.update_grasps()
        self.sim.check()


def lmo_robot(task_name: str, controller: str, robot: str = "x2", seed: int = 0, episode: int = 0,
              image_size: int = 128):  # fmt: skip
    """(LmoRobot over the task world's joints, the SimRobot holding the world and the task's progress)."""
    from wbvla_cli.contracts import CONTROL_DT
    from wbvla_cli.errors import ConfigError
    from wbvla_cli.serve.lmo_robot import LmoRobot

    sim = SimRobot(task_name, "kinematic", robot, seed, episode, image_size)
    try:
        decimation = max(1, int(round(CONTROL_DT / sim.robot.timestep)))
        lr = LmoRobot(WorldJoints(sim, decimation), sim.robot, controller, image_size)
        if abs(lr.ctl.physics_dt - sim.robot.timestep) > 1e-12 or lr.ctl.decimation != decimation:
            raise ConfigError(f"--controller {controller}: trained at {lr.ctl.physics_dt} s x {lr.ctl.decimation}, "
                              f"the task simulator runs {sim.robot.timestep} s x {decimation}")  # fmt: skip
    except Exception:
        sim.close()
        raise
    return lr, sim
