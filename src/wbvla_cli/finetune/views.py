"""Scene views: head-camera images of fresh task layouts from robot poses off the demonstrations' paths, each
labelled with its scene pose, for the auxiliary scene head alone (``finetune --scene-views N``).

Why (docs/vla.md, "Scene views"): traced in closed loop, the scene head trained on the demonstrations' frames
alone says what the demonstrations usually show at that moment rather than what the view shows: from a start
turned 0.15 rad it reads 0.01 rad, and once the policy is 0.2 m off the operator's path it reads the place the
operator would have reached. On held-out demonstration frames it is right to 2 cm because those frames lie on
the same narrow paths. A view here takes one pre-grasp demonstration frame (its arm joints and pelvis height,
and where its object lay relative to the pelvis), perturbs that relative pose (``pos_noise`` m on the object's
place in the pelvis heading frame, ``yaw_noise`` rad on the heading), and renders it in a layout of the same
task drawn from ``default_rng([seed, k])``: another table, other colours, the robot placed so the object lies
where the perturbed pose says. The label is what the simulator then measures; no action is recorded, so the
views teach where things are, never what to do (they train the scene loss only).

Only frames before the demonstration's first closing are used: after it the object moves with the hands and a
fresh layout would show it back on the table. The seeds must differ from the evaluation's (``eval-sim --seed``,
0 by default) and the demonstrations' (``collect-ego --seed``, 100 in the documented recipe): the default is
300, and the held-out views that score the head (``val.view_xy_l1_m``) come from seed + 1.
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable
from dataclasses import dataclass

os.environ.setdefault("MUJOCO_GL", "egl")  # before mujoco loads: offscreen rendering

import mujoco  # noqa: E402
import numpy as np  # noqa: E402

from wbvla_cli.contracts import ARM_DOF  # noqa: E402
from wbvla_cli.errors import ConfigError  # noqa: E402
from wbvla_cli.finetune.data import Demos  # noqa: E402

PER_LAYOUT = 8  # views rendered per compiled layout (a compile costs about as much as a few dozen renders)


@dataclass
class Views:
    images: np.ndarray  # (N, H, W, 3) uint8
    instruction: list[str]  # per view
    scene: np.ndarray  # (N, 3) float32: the object's x, y (m, pelvis heading frame), the pelvis yaw (rad)
    task: list[str]  # per view

    def __len__(self) -> int:
        return len(self.images)

    def of_task(self, name: str) -> Views:
        """The views of one task."""
        ix = [i for i, t in enumerate(self.task) if t == name]
        return Views(self.images[ix], [self.instruction[i] for i in ix], self.scene[ix], [name] * len(ix))


def _pregrasp(demos: Demos, clips: list[int]) -> list[tuple[int, int]]:
    """(clip, t) of every step before the clip's first gripper closing."""
    out = []
    for c in clips:
        closed = np.flatnonzero(demos.grip[c].max(1) > 0.5)
        end = int(closed[0]) if len(closed) else len(demos.grip[c])
        out += [(c, t) for t in range(end)]
    return out


def place(world, executor, scene_pose: np.ndarray, target: str, arm_q: np.ndarray, height: float) -> None:
    """Pose the robot (kinematic executor) so that ``target`` lies at ``scene_pose`` (x, y in the pelvis heading
    frame, pelvis yaw), the arms at ``arm_q``, the pelvis at ``height``; then the forward kinematics."""
    x_b, y_b, yaw = (float(v) for v in scene_pose)
    p = world.body_pos(target)
    c, s = math.cos(yaw), math.sin(yaw)
    executor.place(float(p[0] - (c * x_b - s * y_b)), float(p[1] - (s * x_b + c * y_b)), yaw, height)
    d, sc = world.data, world.scene
    d.qpos[sc.qpos_adr[world.arms]] = np.clip(arm_q, world.q_lower[world.arms], world.q_upper[world.arms])
    mujoco.mj_forward(world.model, d)


POS_NOISE, YAW_NOISE = 0.15, 0.3  # m, rad: the perturbation's standard deviations (module docstring)


def render_views(demos: Demos, per_task: int, seed: int, pos_noise: float = POS_NOISE,
                 yaw_noise: float = YAW_NOISE, advance: Callable[[int], None] | None = None) -> Views:  # fmt: skip
    """``per_task`` views of each task of the demonstrations' training clips (module docstring); ``advance``
    is called once per view (a progress bar)."""
    from wbvla_cli import tasks
    from wbvla_cli.robots import registry
    from wbvla_cli.tasks.executors import KinematicExecutor
    from wbvla_cli.tasks.world import TaskWorld

    robot = registry.get(demos.robot)
    rng = np.random.default_rng([seed, 7])
    images, instr, scene, names = [], [], [], []
    train = demos.train_clips()
    todo = sorted({demos.task[c] for c in train})
    for name in todo:
        task = tasks.get(name)
        frames = _pregrasp(demos, [c for c in train if demos.task[c] == name])
        if not frames:
            raise ConfigError(f"--scene-views: the {name} demonstrations hold no step before a grasp")
        k = 0
        while k * PER_LAYOUT < per_task:
            layout = task.layout(np.random.default_rng([seed, k]), "default", k)
            world = TaskWorld(robot, layout)
            ex = KinematicExecutor()
            ex.reset(world)
            target = next(iter(layout.grasp_points))
            try:
                for _ in range(min(PER_LAYOUT, per_task - k * PER_LAYOUT)):
                    c, t = frames[int(rng.integers(len(frames)))]
                    pose = np.asarray(demos.scene[c][t], np.float64).copy()
                    pose[:2] += rng.normal(0.0, pos_noise, 2)
                    pose[2] = math.remainder(pose[2] + rng.normal(0.0, yaw_noise), math.tau)
                    st = demos.state[c][t]
                    place(world, ex, pose, target, st[:ARM_DOF], float(st[-1]))  # arm joints, height
                    images.append(world.head_frame(demos.image_size))
                    rel = world.to_base(world.body_pos(target))
                    scene.append([rel[0], rel[1], world.base_yaw])
                    instr.append(layout.instruction)
                    names.append(name)
                    if advance is not None:
                        advance(1)
            finally:
                world.close()
            k += 1
    return Views(np.stack(images), instr, np.asarray(scene, np.float32), names)
