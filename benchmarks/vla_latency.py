"""One 10 Hz policy tick of a finetuned VLA on one CPU thread: p50 and p99 latency.

    python benchmarks/vla_latency.py --json [--policy FINETUNE_RUN] [--ticks 200] [--threads 1]

A tick is what the task suite and the robot do every 100 ms: the instruction already tokenised at reset,
the head frame (128x128 RGB) and proprioception to tensors, the VLA trunk and the action decoder, and temporal
ensembling of the chunk into one whole-body action. Without --policy the default architecture (width 192,
depth 4, patch 16, 128 px, the default decoder and chunk) with random weights is timed: latency does not depend
on the weights. Target: p99 <= 100 ms, so the paper's 10 Hz fits one laptop core.
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import numpy as np
import torch


def default_policy(stem: str = "patch"):
    from wbvla_cli.contracts import ARM_DOF
    from wbvla_cli.finetune import model as M
    from wbvla_cli.finetune.config import FinetuneConfig
    from wbvla_cli.finetune.data import REG_DIM, STATE_DIM
    from wbvla_cli.finetune.policy import FinetunedPolicy
    from wbvla_cli.finetune.train import DEFAULT_HEADS
    from wbvla_cli.robots import registry
    from wbvla_cli.vla.model import LatentVLA, VlaArch
    from wbvla_cli.vla.tokenizer import InstructionTokenizer

    c = FinetuneConfig(stem=stem)
    tok = InstructionTokenizer.train(
        ["pick up the snack bag and place it in the basket"], c.vocab_size, c.max_text
    )
    arch = VlaArch(image_size=128, patch=c.patch, stem=c.stem, width=c.width, depth=c.depth, heads=c.heads,
                   vocab=tok.vocab_size, max_text=c.max_text, pad_id=tok.pad_id, head_tokens=DEFAULT_HEADS)  # fmt: skip
    actor = M.Actor(LatentVLA(arch), M.ActionDecoder(c.width, c.decoder_width, c.chunk, True)).eval()
    robot = registry.get("x2")
    meta = {"robot": robot.name, "action_layout": {"arm": list(robot.arms)}, "image_size": 128, "chunk": c.chunk,
            "ensemble": c.ensemble, "use_state": True,
            "normalisation": {"state_mean": [0.0] * STATE_DIM, "state_std": [1.0] * STATE_DIM,
                              "reg_mean": [0.0] * REG_DIM, "reg_std": [0.1] * REG_DIM}}  # fmt: skip
    assert len(robot.arms) == ARM_DOF
    return FinetunedPolicy(actor, tok, meta), sum(p.numel() for p in actor.parameters())


def main(argv: list[str] | None = None) -> int:
    from wbvla_cli.contracts import EpisodeStart, Proprioception, RobotObservation
    from wbvla_cli.finetune.policy import FinetunedPolicy

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--policy", default=None, help="a finetune run (default: the default architecture)")
    ap.add_argument(
        "--stem",
        default="patch",
        choices=("patch", "conv"),
        help="without --policy: the image stem (patch or conv)",
    )
    ap.add_argument("--ticks", type=int, default=200)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    torch.set_num_threads(args.threads)
    if args.policy:
        pol = FinetunedPolicy.load(args.policy)
        params = sum(p.numel() for p in pol.actor.parameters())
    else:
        pol, params = default_policy(args.stem)
    robot, size = pol.robot, pol.image_size
    n = len(robot.actuated_joints)
    pol.reset(EpisodeStart("pick up the snack bag and place it in the basket", robot.name, tuple(robot.arms),
                           np.zeros(14), -np.full(14, 3.0), np.full(14, 3.0), 0.7, size))  # fmt: skip
    rng = np.random.default_rng(0)
    times = []
    for i in range(args.ticks + 10):
        obs = RobotObservation(0.1 * i, rng.integers(0, 255, (size, size, 3), dtype=np.uint8),
                               Proprioception(rng.normal(size=n) * 0.1, np.zeros(n), np.array([1.0, 0, 0, 0]), 0.7),
                               "pick up the snack bag and place it in the basket")  # fmt: skip
        t0 = time.perf_counter()
        pol.act(obs)
        if i >= 10:  # warm-up ticks left out
            times.append(time.perf_counter() - t0)
    ms = np.asarray(times) * 1e3
    stem = pol.actor.vla.arch.stem
    name = args.policy or f"default architecture ({stem} stem), random weights"
    out = {"policy": name, "stem": stem, "parameters": int(params),
           "image_size": size, "chunk": pol.chunk, "threads": args.threads, "ticks": args.ticks,
           "p50_ms": round(float(np.percentile(ms, 50)), 2), "p99_ms": round(float(np.percentile(ms, 99)), 2),
           "max_ms": round(float(ms.max()), 2), "target_p99_ms": 100.0}  # fmt: skip
    print(json.dumps(out) if args.json else "\n".join(f"{k}: {v}" for k, v in out.items()))
    return 0


if __name__ == "__main__":
    sys.exit(main())
