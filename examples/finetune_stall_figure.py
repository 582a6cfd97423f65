"""Where a finetuned policy stalls: forward progress and the executed s_x of the scripted operator and of
finetuned policies in one pick-place episode (episode 0 of seed 0, kinematic executor).

    python examples/finetune_stall_figure.py OUT.png LABEL=RUN [LABEL=RUN ...]

The figure behind docs/vla.md's "Where the closed loop stalls" (docs/figures/finetune_stall.png).
"""

from __future__ import annotations

import math
import os
import sys

import numpy as np

os.environ.setdefault("MUJOCO_GL", "egl")


class _Logged:
    """A task policy that records, at every tick, the time, the base pose (x, y, yaw), the commanded
    s_x, s_y, s_psi, h* and the measured pelvis height."""

    def __init__(self, inner, world, privileged: bool):
        self.inner, self.world, self.rows = inner, world, []
        self.privileged, self.needs_image = privileged, not privileged

    def reset_privileged(self, world, executor) -> None:
        self.inner.reset_privileged(world, executor)

    def reset(self, start) -> None:
        self.inner.reset(start)

    def act(self, obs):
        a = self.inner.act(obs)
        w = self.world
        self.rows.append((w.time, w.base_pos[0], w.base_pos[1], w.base_yaw, *np.asarray(a.command, float)[:4],
                          w.base_pos[2]))  # fmt: skip
        return a


def trace_rows(policy, privileged: bool, task_name: str = "pick-place", episode: int = 0):
    """Rerun episode ``episode`` of seed 0 of ``task_name`` (kinematic executor) with ``policy(task, robot)``
    and return (per-tick rows of :class:`_Logged`, the episode's result)."""
    from wbvla_cli import tasks
    from wbvla_cli.robots import registry
    from wbvla_cli.tasks import executors
    from wbvla_cli.tasks.episode import run_episode
    from wbvla_cli.tasks.world import TaskWorld

    robot, task = registry.get("x2"), tasks.get(task_name)
    world = TaskWorld(robot, task.layout(np.random.default_rng([0, episode]), "default", episode))
    logged = _Logged(policy(task, robot), world, privileged)
    try:
        result = run_episode(task, world, logged, executors.make("kinematic", robot), variant="default", seed=0,
                             episode=episode, image_size=0 if privileged else 128)  # fmt: skip
    finally:
        world.close()
    return np.array(logged.rows), result


def trace(policy, privileged: bool):
    a, result = trace_rows(policy, privileged)
    d, yaw0 = a[:, 1:3] - a[0, 1:3], a[0, 3]
    return a[:, 0], math.cos(yaw0) * d[:, 0] + math.sin(yaw0) * d[:, 1], a[:, 4], result


def policy_items(runs: list[str]) -> list[tuple]:
    """(label, make(task, robot), privileged) for the scripted operator and each "LABEL=RUN" finetune run."""
    from wbvla_cli.finetune.policy import FinetunedPolicy
    from wbvla_cli.tasks import policies

    items = [("scripted operator", lambda task, robot: policies.make("scripted", task, robot), True)]
    for spec in runs:
        label, run = spec.split("=", 1)
        items.append((label, lambda task, robot, run=run: FinetunedPolicy.load(run), False))
    return items


def main(out: str, runs: list[str]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    items = policy_items(runs)
    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(8, 5), sharex=True)
    for label, make, privileged in items:
        t, fwd, sx, r = trace(make, privileged)
        why = "success" if r.success else r.reason.split(": ")[1] if ": " in r.reason else r.reason
        ax1.plot(t, fwd, label=f"{label}: {why}")
        ax2.step(t, sx, where="post", label=label)
    ax1.set_ylabel("forward progress (m)")
    ax1.legend(fontsize=7, loc="lower right")
    ax1.set_title("pick-place, episode 0 of seed 0, kinematic executor", fontsize=9)
    ax2.set_ylabel("executed s_x")
    ax2.set_xlabel("time since the instruction (s)")
    ax2.set_yticks([-1, 0, 1])
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    print("wrote", out)


if __name__ == "__main__":
    if len(sys.argv) < 2:
        sys.exit("usage: python examples/finetune_stall_figure.py OUT.png LABEL=RUN [LABEL=RUN ...]")
    main(sys.argv[1], sys.argv[2:])
