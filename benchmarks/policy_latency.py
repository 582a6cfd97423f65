"""Single-thread inference latency of an exported LMO policy (ONNX Runtime), batch 1.

    python benchmarks/policy_latency.py --json [--policy RUN_OR_EXPORT_DIR]

Without --policy, a policy of the default architecture is exported from an untrained runner (latency
depends on the architecture, not the weights). Reports p50_us and p99_us over --calls calls after a
warm-up; target p99 <= 100 us (the robot computer's budget per 20 ms control tick is the context).
Also reports TorchScript's latency in the same run for comparison.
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


def export_default(d: Path) -> Path:
    from wbvla_cli.lmo.config import PPOConfig, TrainLmoConfig
    from wbvla_cli.lmo.env import LmoEnv
    from wbvla_cli.lmo.export import export_policy
    from wbvla_cli.lmo.train import make_runner

    env = LmoEnv(TrainLmoConfig(num_envs=2, threads=1).env_config(1))
    with contextlib.redirect_stdout(io.StringIO()):
        runner, _ = make_runner(env, PPOConfig(), d / "tb", lambda *a: None, "cpu")
    export_policy(runner, env, d / "policy", "lmo", 1)
    return d / "policy"


def measure(fn, x, calls: int) -> np.ndarray:
    for _ in range(200):
        fn(x)
    ts = np.empty(calls)
    for i in range(calls):
        t0 = time.perf_counter_ns()
        fn(x)
        ts[i] = (time.perf_counter_ns() - t0) / 1e3
    return ts


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--policy", type=Path, default=None)
    ap.add_argument("--calls", type=int, default=5000)
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args(argv)
    torch.set_num_threads(1)
    from wbvla_cli.lmo.export import ExportedPolicy

    with tempfile.TemporaryDirectory() as tmp:
        path = a.policy or export_default(Path(tmp))
        onnx = ExportedPolicy(path, backend="onnx")
        jit = ExportedPolicy(path, backend="torchscript")
        x = np.random.default_rng(0).standard_normal((1, onnx.obs_dim)).astype(np.float32)
        t_onnx = measure(onnx.act, x, a.calls)
        t_jit = measure(jit.act, x, a.calls)
    out = {
        "backend": "onnxruntime",
        "threads": 1,
        "obs_dim": onnx.obs_dim,
        "act_dim": onnx.act_dim,
        "calls": a.calls,
        "p50_us": round(float(np.percentile(t_onnx, 50)), 1),
        "p99_us": round(float(np.percentile(t_onnx, 99)), 1),
        "target_p99_us": 100.0,
        "torchscript_p50_us": round(float(np.percentile(t_jit, 50)), 1),
        "torchscript_p99_us": round(float(np.percentile(t_jit, 99)), 1),
    }
    print(json.dumps(out) if a.json else "\n".join(f"{k}: {v}" for k, v in out.items()))
    return 0


if __name__ == "__main__":
    sys.exit(main())
