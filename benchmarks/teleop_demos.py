"""Demonstration generation speed: scripted-teleop episodes of each task, with and without head-camera rendering.

    python benchmarks/teleop_demos.py --json [--episodes N] [--size S]

One process, one thread. For each task, N episodes (seed 2026) run with the kinematic executor; reported per
task and overall: policy steps/s (10 Hz steps: what a demonstration stores), simulated seconds per wall
second, and the same without rendering (the cost of the frames is the difference, measured in the same run).
The store writes (gzip HDF5) are the clip store's and are measured by benchmarks/ingest.py.
"""

from __future__ import annotations

import argparse
import json
import os
import time

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np  # noqa: E402


def run(task_name: str, episodes: int, size: int) -> dict:
    from wbvla_cli import tasks
    from wbvla_cli.robots import registry
    from wbvla_cli.tasks import executors
    from wbvla_cli.tasks.episode import run_episode
    from wbvla_cli.tasks.teleop import ScriptedTeleop
    from wbvla_cli.tasks.world import TaskWorld

    robot = registry.get("x2")
    task = tasks.get(task_name)
    out = {}
    for label, s in (("render", size), ("no_render", 0)):
        steps = sim_s = wall = 0.0
        ok = 0
        for k in range(episodes):
            w = TaskWorld(robot, task.layout(np.random.default_rng([2026, k]), "default", k))
            frames = []
            t0 = time.perf_counter()
            r = run_episode(task, w, ScriptedTeleop(task), executors.make("kinematic", robot), variant="default",
                            seed=2026, episode=k, image_size=s,
                            recorder=(lambda obs, *a, f=frames: f.append(obs.image)) if s else None)  # fmt: skip
            wall += time.perf_counter() - t0
            w.close()
            steps += r.steps
            sim_s += r.sim_seconds
            ok += r.success
        out[label] = {"policy_steps_per_s": round(steps / wall, 1), "sim_s_per_wall_s": round(sim_s / wall, 2),
                      "steps": int(steps), "wall_s": round(wall, 2), "success": ok}  # fmt: skip
    return out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--episodes", type=int, default=5)
    ap.add_argument("--size", type=int, default=128)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    import torch

    torch.set_num_threads(1)
    from wbvla_cli import tasks

    per = {t: run(t, args.episodes, args.size) for t in tasks.names()}
    tot = {
        k: sum(p[k]["steps"] for p in per.values()) / sum(p[k]["wall_s"] for p in per.values())
        for k in ("render", "no_render")
    }
    result = {
        "benchmark": "teleop_demos",
        "episodes_per_task": args.episodes,
        "size": args.size,
        "policy_hz": 10,
        "per_task": per,
        "policy_steps_per_s_render": round(tot["render"], 1),
        "policy_steps_per_s_no_render": round(tot["no_render"], 1),
        "render_share_of_time": round(1 - tot["render"] / tot["no_render"], 3),
    }
    print(json.dumps(result, indent=None if args.json else 2))


if __name__ == "__main__":
    main()
