"""Physics steps per second of the two batched simulators on the same machine, in one run.

    python benchmarks/warp_throughput.py --worlds 4096 --json          # on a GPU
    CUDA_VISIBLE_DEVICES= python benchmarks/warp_throughput.py --worlds 16 --device cpu --json

``warp_physics_steps_per_s``: worlds x physics steps / s of MuJoCo Warp holding PD targets (decimation 4, the
derived quantities refreshed after each control step as the C backend does); ``c_physics_steps_per_s``: the
same for C MuJoCo (``mujoco.batch``) on ``--threads`` CPU threads, at ``--c-worlds`` (default: the same count,
capped at 1024: the C rate is flat in the world count); ``env_steps_per_s`` = physics / decimation.
The first Warp call compiles its kernels (cached afterwards); it is excluded and reported as ``warp_compile_s``.

``--lmo-envs N``: also the training environment (``LmoEnv``, the reference Stage II recipe: randomisation, lags,
pushes, arm replay) stepped with random actions made on its device: ``lmo_{warp,c,c_torch}_env_steps_per_s``
and ``lmo_{...}_host_ms_per_step``, the part of a step outside the physics (commands, references, rewards,
observations, resets): on warp the environment's torch on the simulator's device, on C its numpy, and
``c_torch`` the same torch code on CPU tensors over the C backend's memory (what the Array API port costs on a
CPU). On a GPU the physics launches asynchronously, so there the split is indicative; the env steps/s are not.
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


def lmo_rate(
    backend: str, num_envs: int, seconds: float, threads: int, arrays: str = "auto"
) -> tuple[float, float]:
    """(env steps / s, host ms per step outside the physics) of LmoEnv on ``backend``."""
    import dataclasses
    from pathlib import Path

    import torch
    import yaml

    from wbvla_cli.config import build
    from wbvla_cli.lmo.config import TrainLmoConfig
    from wbvla_cli.lmo.env import LmoEnv

    raw = yaml.safe_load(
        (Path(__file__).parents[1] / "examples" / "train_lmo_reference_hold.yaml").read_text()
    )
    cfg = build(TrainLmoConfig, {**raw, "num_envs": num_envs, "threads": threads, "init": "unused"})
    env = LmoEnv(dataclasses.replace(cfg.env_config(2), backend=backend, arrays=arrays))
    act = lambda: 0.3 * torch.randn(num_envs, env.num_actions, device=env.device)  # noqa: E731
    env.step(act())
    n, env.physics_s, t0 = 0, 0.0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        env.step(act())
        n += 1
    wall = time.perf_counter() - t0
    return num_envs * n / wall, 1e3 * (wall - env.physics_s) / n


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
    ap.add_argument("--lmo-envs", type=int, default=0, help="also time LmoEnv at this many envs (0: skip)")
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
    if args.lmo_envs:
        n_c = min(args.lmo_envs, 1024)
        for name, backend, n, arrays in (("warp", "warp", args.lmo_envs, "auto"), ("c", "mujoco", n_c, "numpy"),
                                         ("c_torch", "mujoco", n_c, "torch")):  # fmt: skip
            sps, host_ms = lmo_rate(backend, n, args.seconds, args.threads, arrays)
            out.update({f"lmo_{name}_envs": n, f"lmo_{name}_env_steps_per_s": round(sps),
                        f"lmo_{name}_host_ms_per_step": round(host_ms, 2)})  # fmt: skip
    print(json.dumps(out) if args.json else "\n".join(f"{k}: {v}" for k, v in out.items()))
    return 0


if __name__ == "__main__":
    sys.exit(main())
