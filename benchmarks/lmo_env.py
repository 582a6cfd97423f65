"""LMO environment throughput against the bare batched simulator, and the PPO iteration split.

    python benchmarks/lmo_env.py --json [--robot x2] [--num-envs 1024] [--threads 2]

All figures come from one run (compare ratios, not absolute rates):
- env_control_steps_per_s: LmoEnv.step with observations, all reward terms, domain randomisation at the
  table's level (native actuator lag, observation lags, torque injection, pushes, resets with re-randomised
  models), arm clips (Stage II), under random actions (std 0.3), so robots walk, stumble, fall and reset.
- env_overhead_ratio: the fraction of the env's wall time spent in the bare batched simulator's step on
  those same states, i.e. env steps/s over what the bare simulator achieves on identical physics
  (``bare_same_states_control_steps_per_s``); target >= 0.80.
- ratio_vs_standing_sim: env steps/s over BatchedSim.step with robots standing still on held targets
  (``bare_standing_control_steps_per_s``, measured before and after): physics of falling, pushed and
  randomised robots costs more than quiet standing, so this ratio is lower; it is reported for honesty.
- ppo: one rsl-rl OnPolicyRunner iteration (num_envs x 24 steps): collection seconds (env + policy
  inference) against update seconds (5 epochs x 4 mini-batches with symmetry augmentation).
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import os
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np  # noqa: E402
import torch  # noqa: E402

from wbvla_cli.lmo.config import PPOConfig, TrainLmoConfig  # noqa: E402
from wbvla_cli.lmo.env import LmoEnv  # noqa: E402
from wbvla_cli.sim.batched import BatchedSim  # noqa: E402


def bare_rate(env: LmoEnv, seconds: float) -> float:
    sim = BatchedSim(env.scene, env.num_envs, threads=env.cfg.threads, decimation=env.cfg.decimation)
    targets = np.tile(env.default, (env.num_envs, 1))
    for _ in range(5):
        sim.step(targets)
    n, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        sim.step(targets)
        n += env.num_envs
    return n / (time.perf_counter() - t0)


def env_rate(env: LmoEnv, seconds: float) -> tuple[float, float]:
    """(env control steps/s, fraction of the env's step time spent inside the simulator's step)."""
    gen = torch.Generator().manual_seed(0)
    acts = [torch.randn(env.num_envs, env.num_actions, generator=gen) * 0.3 for _ in range(8)]
    for i in range(5):
        env.step(acts[i % 8])
    env.physics_s = 0.0
    n, i, t0 = 0, 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        env.step(acts[i % 8])
        n += env.num_envs
        i += 1
    wall = time.perf_counter() - t0
    return n / wall, env.physics_s / wall


def ppo_split(env: LmoEnv, iterations: int) -> dict:
    from wbvla_cli.lmo.train import make_runner

    times: list[tuple[float, float]] = []

    def on_it(it, extras, losses, collect, learn, logger):
        times.append((collect, learn))

    with tempfile.TemporaryDirectory() as d, contextlib.redirect_stdout(io.StringIO()):
        runner, _ = make_runner(env, PPOConfig(), Path(d), on_it, "cpu")
        runner.learn(iterations + 1)
    c = float(np.mean([t[0] for t in times[1:]]))
    u = float(np.mean([t[1] for t in times[1:]]))
    steps = env.num_envs * PPOConfig().num_steps_per_env
    return {"collect_s": c, "update_s": u, "collect_fraction": c / (c + u), "steps_per_iteration": steps,
            "train_steps_per_s": steps / (c + u)}  # fmt: skip


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--robot", default="x2")
    ap.add_argument("--num-envs", type=int, default=1024)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--seconds", type=float, default=6.0)
    ap.add_argument("--ppo-iterations", type=int, default=2)
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args(argv)
    torch.set_num_threads(a.threads)
    cfg = TrainLmoConfig(robot=a.robot, num_envs=a.num_envs, threads=a.threads, stages=(1, 2)).env_config(2)
    env = LmoEnv(cfg)
    bare = bare_rate(env, a.seconds)
    rate, physics_fraction = env_rate(env, a.seconds)
    bare2 = bare_rate(env, a.seconds)  # bracket the env measurement against drift
    bare = 0.5 * (bare + bare2)
    out = {
        "robot": a.robot,
        "num_envs": a.num_envs,
        "threads": a.threads,
        "bare_standing_control_steps_per_s": round(bare, 1),
        "env_control_steps_per_s": round(rate, 1),
        "bare_same_states_control_steps_per_s": round(rate / physics_fraction, 1),
        "env_overhead_ratio": round(physics_fraction, 3),
        "ratio_vs_standing_sim": round(rate / bare, 3),
        "target_env_overhead_ratio": 0.80,
        "ppo": {
            k: round(v, 4) if isinstance(v, float) else v for k, v in ppo_split(env, a.ppo_iterations).items()
        },
    }
    if a.json:
        print(json.dumps(out))
    else:
        for k, v in out.items():
            print(f"{k}: {v}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
