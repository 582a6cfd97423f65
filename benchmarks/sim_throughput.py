"""Simulator throughput: raw mj_step against the batched simulator, and head-camera render rate.

    python benchmarks/sim_throughput.py --robot x2 --json

All figures come from one run (the machines are noisy: compare ratios, not absolute rates).
raw_steps_per_s: single-thread mj_step on one MjData. batched_steps_per_s_{1,2}t: physics steps per
second of the batched simulator at N envs with 1 and 2 threads (decimation 4, PD targets held).
ratio_1t = batched_1t / raw; ratio_2t = batched_2t / (2 x raw). ratio_{1,2}t_persistent: the same with one
MjData kept per env (mujoco.batch's persistent mode, which BatchedSim used before: under MuJoCo 4.1 its
memory traffic costs about a fifth of the throughput). render_fps_{128,224}: head-camera frames per second in
a scene with props.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

os.environ.setdefault("MUJOCO_GL", "egl")

import mujoco  # noqa: E402
import numpy as np  # noqa: E402

from wbvla_cli import robots  # noqa: E402
from wbvla_cli.robots.posture import compensated_targets, standing_qpos  # noqa: E402
from wbvla_cli.sim.batched import BatchedSim  # noqa: E402
from wbvla_cli.sim.render import CameraRenderer  # noqa: E402
from wbvla_cli.sim.scene import SceneSpec, build_scene  # noqa: E402
from wbvla_cli.sim.standsquat import default_props  # noqa: E402


def raw_rate(scene, seconds: float) -> float:
    m = scene.model
    d = mujoco.MjData(m)
    d.qpos[:] = standing_qpos(scene)
    d.ctrl[:] = compensated_targets(scene, scene.robot.default_vector())
    for _ in range(200):
        mujoco.mj_step(m, d)
    n, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        for _ in range(200):
            mujoco.mj_step(m, d)
        n += 200
    return n / (time.perf_counter() - t0)


def batched_rate(
    scene, num_envs: int, threads: int, seconds: float, decimation: int = 4, persistent: bool = False
) -> float:
    sim = BatchedSim(scene, num_envs, threads=threads, decimation=decimation, persistent=persistent)
    targets = np.broadcast_to(
        compensated_targets(scene, scene.robot.default_vector()), (num_envs, sim.nj)
    ).copy()
    for _ in range(5):
        sim.step(targets)
    n, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        sim.step(targets)
        n += num_envs * decimation
    return n / (time.perf_counter() - t0)


def render_rate(scene, size: int, frames: int) -> float:
    d = mujoco.MjData(scene.model)
    d.qpos[:] = standing_qpos(scene)
    mujoco.mj_forward(scene.model, d)
    with CameraRenderer(scene.model, size, size, scene.robot.head_camera.name) as r:
        r.render(d)
        t0 = time.perf_counter()
        for _ in range(frames):
            r.render(d)
        return frames / (time.perf_counter() - t0)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--robot", default="x2")
    ap.add_argument("--num-envs", type=int, default=256)
    ap.add_argument("--seconds", type=float, default=4.0, help="measurement time per figure")
    ap.add_argument("--render-frames", type=int, default=300)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    spec = robots.get(args.robot)
    bare = build_scene(spec)  # physics figures: robot on a floor
    # interleave raw and batched measurements so drift in machine load affects both alike
    raw, b1, b2, p1, p2 = [], [], [], [], []
    for _ in range(2):
        raw.append(raw_rate(bare, args.seconds / 2))
        b1.append(batched_rate(bare, args.num_envs, 1, args.seconds / 2))
        b2.append(batched_rate(bare, args.num_envs, 2, args.seconds / 2))
        p1.append(batched_rate(bare, args.num_envs, 1, args.seconds / 2, persistent=True))
        p2.append(batched_rate(bare, args.num_envs, 2, args.seconds / 2, persistent=True))
    raw_r, b1_r, b2_r = float(np.mean(raw)), float(np.mean(b1)), float(np.mean(b2))
    p1_r, p2_r = float(np.mean(p1)), float(np.mean(p2))
    props = build_scene(spec, SceneSpec(props=default_props()))
    out = {
        "robot": spec.name,
        "num_envs": args.num_envs,
        "decimation": 4,
        "physics_dt": float(bare.model.opt.timestep),
        "raw_steps_per_s": round(raw_r),
        "batched_steps_per_s_1t": round(b1_r),
        "batched_steps_per_s_2t": round(b2_r),
        "ratio_1t": round(b1_r / raw_r, 3),
        "ratio_2t": round(b2_r / (2 * raw_r), 3),
        "ratio_1t_persistent": round(p1_r / raw_r, 3),
        "ratio_2t_persistent": round(p2_r / (2 * raw_r), 3),
        "control_steps_per_s_2t": round(b2_r / 4),
        "render_fps_128": round(render_rate(props, 128, args.render_frames), 1),
        "render_fps_224": round(render_rate(props, 224, args.render_frames), 1),
        "cpus": os.cpu_count(),
        "mujoco": mujoco.__version__,
    }
    if args.json:
        print(json.dumps(out))
    else:
        for k, v in out.items():
            print(f"{k:28s} {v}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
