"""Teleoperated demonstrations: one episode of a task, recorded at the policy rate (10 Hz) into the clip store.

One episode is one segment and one clip (``domain = "task"``, primitive ``manipulate``). Per step, before
the action is applied: the head RGB frame and

=================  ==========  ====================================================================
array              shape       meaning
=================  ==========  ====================================================================
joint_pos          (T, J)      actuated joint positions (robot.actuated_joints order), rad
joint_vel          (T, J)      their velocities, rad/s
base_quat          (T, 4)      pelvis orientation, wxyz (world)
stance_height      (T,)        pelvis height above the floor, m
arm_targets        (T, 14)     arm joint targets the operator sent, rad (AgiBot World's arm order)
gripper            (T, 2)      gripper closure commands, 0 open .. 1 closed
loco_command       (T, 4)      s_x, s_y, s_psi in {-1, 0, 1} and h* (m)
subgoal_flags      (T, 2)      uint8: subgoal 1 / 2 achieved before this step
arm_joints         (T, 14)     measured arm joint positions (what the LAM and AgiBot tooling read)
scene_pose         (T, 3)      privileged, for training only: the task's first grasped object's centre in the
                               pelvis heading frame (x ahead, y left, m) and the pelvis yaw in the scene frame
                               (rad; the task faces its object at 0): ``finetune --scene-weight``'s targets
driver             (T,)        uint8, ``--dagger`` only: 1 where the learner's action was executed
=================  ==========  ====================================================================

and per episode (segment attributes): task, variant, seed, episode, success, per-subgoal results, the failure
reason, the executor, the instruction; with ``--dagger RUN`` also the learner run, the operator's share
(``dagger_beta``), the block length and the share of steps the learner drove (:mod:`wbvla_cli.tasks.dagger`).
"""

from __future__ import annotations

import json
import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from wbvla_cli.contracts import FLAG_AXES
from wbvla_cli.data import generators
from wbvla_cli.data import primitives as P
from wbvla_cli.data.store import SegmentData
from wbvla_cli.errors import ConfigError

GENERATOR = "teleop"
GENERATOR_VERSION = 1


@dataclass(frozen=True)
class TeleopConfig:
    task: str = "bag-packing"
    variant: str = "default"
    executor: str = "kinematic"
    robot: str = "x2"
    size: int = 128
    arm_noise: float = 0.0  # rad: std of the arm-target noise executed (not recorded), DART
    loco_noise: float = 0.0  # chance per 0.8 s of a walk that a wrong flag is executed (not recorded), DART
    loco_noise_axes: tuple[str, ...] = FLAG_AXES  # the flags loco_noise may push
    dagger: str = ""  # a finetune run that drives while the operator labels (DAgger, tasks/dagger.py)
    dagger_beta: float = 0.5  # with dagger: the share of blocks the operator drives
    dagger_block_s: float = 2.0  # with dagger: the length of one driver's block, s


class ArmNoise:
    """Noise on the executed arm targets while the grippers are open (the approaches), held for ``hold``
    policy steps and then drawn anew (half the holds clean), so the recorded operator corrects deviations the
    way a policy will meet them (DART, Laskey et al. 2017): the demonstrations then cover the states a slightly
    wrong policy visits on its way to a grasp."""

    def __init__(self, std: float, rng: np.random.Generator, hold: int = 5):
        self.std, self.rng, self.hold = float(std), rng, int(hold)
        self.k = 0
        self.offset: np.ndarray = np.zeros(0)

    def __call__(self, arm: np.ndarray, grip: np.ndarray) -> np.ndarray:
        if (np.asarray(grip) >= 0.5).any():  # holding or closing on an object: steady hands
            self.k, self.offset = 0, np.zeros(arm.shape)
            return arm
        if self.k % self.hold == 0:
            on = self.rng.random() < 0.5
            self.offset = self.rng.normal(0.0, self.std, arm.shape) if on else np.zeros(arm.shape)
        self.k += 1
        return arm + self.offset


class LocoNoise:
    """Wrong locomotion flags executed while the operator walks the robot (its :class:`~wbvla_cli.tasks.teleop.Walk`
    phases), never while it reaches or grasps: every ``hold`` policy steps, with chance ``rate``, one axis
    of ``axes`` (forward 0, lateral 1, yaw 2; drawn evenly) is pushed to a random -1 or +1 for the next
    ``hold`` steps. The
    labels stay the operator's, who watches the robot and steers back (its kept heading and line), so the
    demonstrations show the way back from a wrong turn or step: what a policy needs once one of its own flags is
    wrong (docs/vla.md: the approach walks end turned away). DART, Laskey et al. 2017, on the base."""

    def __init__(self, rate: float, rng: np.random.Generator, walking: Callable[[], bool], hold: int = 8,
                 axes: Sequence[int] = (0, 1, 2)):  # fmt: skip
        self.rate, self.rng, self.walking, self.hold = float(rate), rng, walking, int(hold)
        self.axes = tuple(int(a) for a in axes)
        self.k = 0
        self.push: tuple[int, float] | None = None  # (axis, flag) of the hold under way

    def __call__(self, cmd: np.ndarray) -> np.ndarray:
        if not self.walking():
            self.k, self.push = 0, None
            return cmd
        if self.k % self.hold == 0:
            self.push = None
            if self.rng.random() < self.rate:
                axis = self.axes[int(self.rng.integers(0, len(self.axes)))]
                self.push = (axis, float(self.rng.choice((-1.0, 1.0))))
        self.k += 1
        if self.push is None:
            return cmd
        out = np.array(cmd, dtype=np.float64, copy=True)
        out[self.push[0]] = self.push[1]
        return out


class TeleopGenerator:
    """Episodes of the scripted teleoperator (the collect-ego worker interface: ``clip(index)``)."""

    def __init__(self, cfg: TeleopConfig, seed: int):
        os.environ.setdefault("MUJOCO_GL", "egl")
        from wbvla_cli import tasks
        from wbvla_cli.robots import registry

        self.cfg, self.seed = cfg, int(seed)
        # --task all: episode i is task i mod 4's episode i // 4, the scene of that task's own collection
        self.tasks = [tasks.get(n) for n in tasks.names()] if cfg.task == "all" else [tasks.get(cfg.task)]
        for t in self.tasks:
            tasks.check_variant(t, cfg.variant)
        self.robot = registry.get(cfg.robot)
        self.learner = None
        if cfg.dagger:
            from wbvla_cli.tasks import policies

            self.learner = policies.make(cfg.dagger, self.tasks[0], self.robot)

    def clip(self, index: int) -> SegmentData:
        from wbvla_cli.tasks import executors
        from wbvla_cli.tasks.episode import POLICY_HZ, run_episode
        from wbvla_cli.tasks.teleop import ScriptedTeleop
        from wbvla_cli.tasks.world import TaskWorld

        cfg = self.cfg
        task, episode = self.tasks[index % len(self.tasks)], index // len(self.tasks)
        rng = np.random.default_rng([self.seed, episode])
        layout = task.layout(rng, cfg.variant, episode)
        world = TaskWorld(self.robot, layout)
        rows: dict[str, list] = {k: [] for k in ("frames", "joint_pos", "joint_vel", "base_quat", "stance_height",
                                                 "arm_targets", "gripper", "loco_command", "subgoal_flags", "arm_joints", "scene_pose")}  # fmt: skip
        mix = None
        target = next(iter(layout.grasp_points))  # the object the task first grasps

        def record(obs, arm, grip, cmd, flags) -> None:
            rows["frames"].append(obs.image)
            rows["joint_pos"].append(obs.joint_pos)
            rows["joint_vel"].append(obs.joint_vel)
            rows["base_quat"].append(obs.base_quat)
            rows["stance_height"].append(obs.stance_height)
            rows["arm_targets"].append(arm)
            rows["gripper"].append(grip)
            rows["loco_command"].append(cmd)
            rows["subgoal_flags"].append(flags.astype(np.uint8))
            rows["arm_joints"].append(obs.joint_pos[world.arms])
            rows["scene_pose"].append([*world.to_base(world.body_pos(target))[:2], world.base_yaw])

        try:
            noise = (
                ArmNoise(cfg.arm_noise, np.random.default_rng([self.seed, episode, 1]))
                if cfg.arm_noise
                else None
            )
            op = ScriptedTeleop(task)
            loco = (
                LocoNoise(
                    cfg.loco_noise,
                    np.random.default_rng([self.seed, episode, 2]),
                    op.walking,
                    axes=[FLAG_AXES.index(a) for a in cfg.loco_noise_axes],
                )  # fmt: skip
                if cfg.loco_noise
                else None
            )
            policy: Any = op
            if self.learner is not None:
                from wbvla_cli.tasks.dagger import MixedControl

                mix = MixedControl(op, self.learner, cfg.dagger_beta, cfg.dagger_block_s,
                                   np.random.default_rng([self.seed, episode, 3]), cfg.size)  # fmt: skip
                policy = mix
            result = run_episode(task, world, policy, executors.make(cfg.executor, self.robot),
                                 variant=cfg.variant, seed=self.seed, episode=episode, image_size=cfg.size,
                                 recorder=record, perturb=noise, perturb_command=loco,
                                 executed=(lambda: mix.executed) if mix is not None else None)  # fmt: skip
        finally:
            world.close()
        n = len(rows["frames"])
        per_frame: dict[str, np.ndarray[Any, Any]] = {
            k: np.asarray(v, dtype=np.float32)
            for k, v in rows.items()
            if k not in ("frames", "subgoal_flags")
        }
        flags: np.ndarray[Any, Any] = np.asarray(rows["subgoal_flags"], dtype=np.uint8).reshape(n, 2)
        per_frame["subgoal_flags"] = flags
        dagger: dict[str, Any] = {}
        if mix is not None:  # per step: 1 where the learner's action was executed, 0 the operator's
            per_frame["driver"] = np.asarray(mix.driver[:n], dtype=np.uint8).reshape(n)
            dagger = {"dagger": str(cfg.dagger), "dagger_beta": float(cfg.dagger_beta),
                      "dagger_block_s": float(cfg.dagger_block_s),
                      "learner_share": float(per_frame["driver"].mean()) if n else 0.0}  # fmt: skip
        intr = self.robot.head_camera.intrinsics(cfg.size, cfg.size)
        return SegmentData(
            frames=np.asarray(rows["frames"], dtype=np.uint8),
            timestamps=np.arange(n) / POLICY_HZ,
            attrs={
                "source_kind": "synthetic",
                "generator": GENERATOR,
                "generator_version": GENERATOR_VERSION,
                "seed": self.seed,
                "index": int(index),
                "robot": self.robot.name,
                "primitive": P.MANIPULATE,
                "domain": "task",
                "task": task.name,
                "variant": cfg.variant,
                "executor": cfg.executor,
                "arm_noise": float(cfg.arm_noise),
                "loco_noise": float(cfg.loco_noise),
                "loco_noise_axes": ",".join(cfg.loco_noise_axes),
                **dagger,
                "episode": int(episode),
                "success": bool(result.success),
                "reason": result.reason,
                "subgoals": json.dumps(result.subgoals),
                "instruction": result.instruction,
                "joint_order": list(self.robot.actuated_joints),
                "fps": POLICY_HZ,
                "intrinsics": [float(intr[0, 0]), float(intr[1, 1]), float(intr[0, 2]), float(intr[1, 2])],
            },  # fmt: skip
            per_frame=per_frame,
        )

    def close(self) -> None:
        pass


def episode_table(store) -> list[dict]:
    """Per teleop episode of a clip store: task, variant, seed, episode, success, subgoals, reason, steps."""
    import h5py

    rows = []
    for clip in store.clips:
        if clip.domain != "task":
            continue
        with h5py.File(store.path / "segments" / f"{clip.segment}.h5", "r") as f:
            a = dict(f.attrs)
        sub = a.get("subgoals", "{}")
        rows.append({
            "clip_id": clip.clip_id, "task": str(a.get("task")), "variant": str(a.get("variant")),
            "seed": int(a.get("seed", 0)), "episode": int(a.get("episode", 0)), "success": bool(a.get("success")),
            "subgoals": json.loads(sub) if isinstance(sub, str) else sub, "reason": str(a.get("reason", "")),
            "steps": int(clip.length),
        })  # fmt: skip
    return rows


# ------------------------------------------------------------------ collect-ego --synthetic teleop
def _generator(settings: dict[str, Any], seed: int) -> TeleopGenerator:
    return TeleopGenerator(TeleopConfig(**settings), seed)


def _settings(cfg) -> dict[str, Any]:
    return {"task": cfg.task, "variant": cfg.variant, "executor": cfg.executor, "robot": cfg.robot,
            "size": cfg.size, "arm_noise": cfg.arm_noise, "loco_noise": cfg.loco_noise,
            "loco_noise_axes": tuple(cfg.loco_noise_axes),
            "dagger": str(cfg.dagger) if cfg.dagger else "", "dagger_beta": cfg.dagger_beta,
            "dagger_block_s": cfg.dagger_block_s}  # fmt: skip


def _check(cfg) -> None:
    from wbvla_cli import tasks
    from wbvla_cli.robots import registry
    from wbvla_cli.tasks import executors
    from wbvla_cli.tasks.world import check_robot

    for name in tasks.names() if cfg.task == "all" else (cfg.task or "",):
        tasks.check_variant(tasks.get(name), cfg.variant)
    robot = registry.get(cfg.robot)
    check_robot(robot)
    executors.make(cfg.executor, robot)
    if cfg.dagger:
        from pathlib import Path

        from wbvla_cli.tasks import policies

        if not Path(cfg.dagger).is_dir():
            raise ConfigError(
                f"--dagger {cfg.dagger}: not a directory (give a finetune run: the learner that drives)"
            )
        size = policies.check(str(cfg.dagger), robot.name, flag="--dagger")
        if size != cfg.size:
            raise ConfigError(
                f"--dagger {cfg.dagger}: the policy reads {size}px head images, --size is {cfg.size}"
            )


def _summarise(run, store) -> dict[str, Any]:
    episodes = episode_table(store)
    run.write_json("episodes.json", episodes)
    return {
        "episodes": {
            "total": len(episodes),
            "success": sum(r["success"] for r in episodes),
            "subgoals": {  # every task's subgoals (their names differ across tasks), in order of appearance
                k: sum(r["subgoals"][k]["success"] for r in episodes if k in r["subgoals"])
                for k in dict.fromkeys(k for r in episodes for k in r["subgoals"])
            },
        }
    }


SOURCE = generators.SyntheticSource(
    "teleop",
    f"{__name__}:_generator",
    _settings,
    "task",
    label="teleop {task} episodes",
    check=_check,
    summarise=_summarise,
)
generators.register(SOURCE)
