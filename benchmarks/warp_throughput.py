"""Physics steps per second of the two batched simulators on the same machine, in one run.

    python benchmarks/warp_throughput.py --worlds 4096 --json          # on a GPU
    CUDA_VISIBLE_DEVICES= python benchmarks/warp_throughput.py --worlds 16 --device cpu --json

``warp_physics_steps_per_s``: worlds x physics steps / s of MuJoCo Warp holding PD targets (decimation 4, the
derived quantities refreshed after each control step as the C backend does); ``c_physics_steps_per_s``: the
same for C MuJoCo (``mujoco.batch``) on ``--threads`` CPU threads, at ``--c-worlds`` (default: the same count,
capped at 1024: the C rate is flat in the world count); ``env_steps_per_s`` = physics / decimation.
The first Warp call compiles its kernels (cached afterwards); it is excluded and reported as ``warp_compile_s``.
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import numpy as np


def rate(sim, seconds: float) -> float:
    targets = np.tile(sim.default_targets, (sim.num_envs, 1))
    sim.step(targets)
    n, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        sim.step(targets)
        n += 1
    if hasattr(sim, "wp"):
        sim.wp.synchronize()
    return sim.num_envs * n * sim.decimation / (time.perf_counter() - t0)


def main(argv: list[str] | None = None) -> int:
    from wbvla_cli.robots import registry
    from wbvla_cli.sim.batched import BatchedSim
    from wbvla_cli.sim.scene import build_scene
    from wbvla_cli.sim.warp_backend import WarpSim

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--worlds", type=int, default=4096)
    ap.add_argument("--c-worlds", type=int, default=None)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--device", default="auto")
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    scene = build_scene(registry.get("x2"))
    t0 = time.perf_counter()
    w = WarpSim(scene, args.worlds, device=args.device)
    w.step(np.tile(w.default_targets, (w.num_envs, 1)))
    w.wp.synchronize()
    compile_s = time.perf_counter() - t0
    warp = rate(w, args.seconds)
    cw = args.c_worlds or min(args.worlds, 1024)
    c = rate(BatchedSim(scene, cw, threads=args.threads), args.seconds)
    out = {"robot": "x2", "device": w.device, "worlds": args.worlds, "decimation": w.decimation,
           "warp_compile_s": round(compile_s, 1), "warp_physics_steps_per_s": round(warp),
           "warp_env_steps_per_s": round(warp / w.decimation), "c_worlds": cw, "c_threads": args.threads,
           "c_physics_steps_per_s": round(c), "c_env_steps_per_s": round(c / 4), "warp_over_c": round(warp / c, 3),
           "target_physics_steps_per_s": 500_000}  # fmt: skip
    print(json.dumps(out) if args.json else "\n".join(f"{k}: {v}" for k, v in out.items()))
    return 0


if __name__ == "__main__":
    sys.exit(main())
