"""The recovery latch measured from upright and from a baseline, over one pick-place episode (the figure of
docs/model_card_x2.md, "The recovery latch from a baseline").

    python examples/latch_baseline_figure.py --out docs/figures/latch_baseline_pickplace.png [--seed 1 --episode 0]

Runs the scripted operator over ``--executor lmo:x2-lmo`` twice on the same episode, the shipped weights with the
latch from upright (no baseline and no release, as trained) and with the shipped sidecar's latch (a 2 s
baseline, released at a 0.1 tilt), and draws per control
step the base's tilt |g_xy|, when the latch holds (the robot steps at a zero command), the base's heading and
its lateral position, with the operator's phases shaded where the arm reaches the bag down to the basket.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from wbvla_cli.plotting import _plt
from wbvla_cli.robots import get as get_robot
from wbvla_cli.tasks import executors
from wbvla_cli.tasks import get as get_task
from wbvla_cli.tasks.episode import run_episode
from wbvla_cli.tasks.teleop import Carry, ScriptedTeleop, Walk
from wbvla_cli.tasks.world import TaskWorld


def trace(seed: int, episode: int, as_trained: bool) -> tuple[dict[str, np.ndarray], bool]:
    robot, task = get_robot("x2"), get_task("pick-place")
    ex = executors.make("lmo:x2-lmo", robot)
    latch = ex.ctl.runner.recovery
    if as_trained:  # the latch the weights were trained with: tilt from upright, no hysteresis
        latch.baseline_steps, latch.release = 0, 0.0
    world = TaskWorld(robot, task.layout(np.random.default_rng([seed, episode]), "default", episode))
    op = ScriptedTeleop(task)
    rows: list[tuple[float, ...]] = []
    step = ex.step
    last_walk = -1  # the placing is the carries after the script's last walk (the side step to the basket)

    def logged(u):
        nonlocal last_walk
        if last_walk < 0:  # the script exists once the episode has reset the operator
            last_walk = max(i for i, ph in enumerate(op.phases) if isinstance(ph, Walk))
        step(u)
        g = world.projected_gravity
        placing = not op.finished and isinstance(op.phases[op.index], Carry) and op.index > last_walk
        rows.append((world.time, float(np.hypot(g[0], g[1])), float(latch.left[0] > 0), world.base_yaw,
                     float(world.base_pos[1]), float(placing)))  # fmt: skip

    ex.step = logged  # type: ignore[method-assign]
    r = run_episode(task, world, op, ex, variant="default", seed=seed, episode=episode)
    world.close()
    a = np.array(rows)
    return {k: a[:, i] for i, k in enumerate(("t", "tilt", "latch", "yaw", "y", "placing"))}, r.success


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--episode", type=int, default=0)
    args = ap.parse_args()
    runs = {"latch from upright (as trained)": trace(args.seed, args.episode, True),
            "latch from a 2 s baseline, released at 0.1 (shipped)": trace(args.seed, args.episode, False)}  # fmt: skip
    plt = _plt()
    fig, axes = plt.subplots(4, 1, figsize=(10, 9), sharex=True)
    for (label, (d, ok)), c in zip(runs.items(), ("tab:red", "tab:blue"), strict=True):
        name = f"{label}: {'placed' if ok else 'not placed'}"
        axes[0].plot(d["t"], d["tilt"], c, lw=0.8, label=name)
        axes[1].fill_between(d["t"], 0, d["latch"], color=c, alpha=0.35, step="post", label=name)
        axes[2].plot(d["t"], d["yaw"], c, lw=1.0)
        axes[3].plot(d["t"], d["y"], c, lw=1.0)
        for ax in axes:
            ax.fill_between(d["t"], 0, 1, where=d["placing"] > 0, color=c, alpha=0.08,
                            transform=ax.get_xaxis_transform())  # fmt: skip
    axes[0].axhline(0.2, color="k", ls="--", lw=0.8)
    axes[0].set_ylabel("tilt |g_xy|")
    axes[0].legend(loc="upper left", fontsize=8)
    axes[1].set_ylabel("latch holds")
    axes[2].set_ylabel("heading (rad)")
    axes[3].set_ylabel("base y (m)")
    axes[3].set_xlabel("time (s); shaded: the arm lowers the bag to the basket")
    fig.suptitle(f"pick-place, seed {args.seed} episode {args.episode}, scripted operator over lmo:x2-lmo")
    fig.tight_layout()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out, dpi=110)
    print(args.out)


if __name__ == "__main__":
    main()
