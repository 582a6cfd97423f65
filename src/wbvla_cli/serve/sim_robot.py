"""The task suite's MuJoCo world as the robot of :class:`~wbvla_cli.serve.robot.RobotLoop` (``--sim TASK``):
the head camera, proprioception, the arm targets and the executor (kinematic or an LMO controller) at 50 Hz."""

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
        self.fell = self.fell or bool(self.world.fallen())
        k = 0 if not self.done[0] else 1
        if self.task.check(self.world)[k]:
            self.done[k] = True

    @property
    def finished(self) -> bool:
        return self.fell or self.done[1]

    def close(self) -> None:
        self.world.close()
