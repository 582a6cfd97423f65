"""pretrain-vla training throughput and model FLOPs utilisation (MFU) on this machine.

    python benchmarks/vla_train.py --json [--batch-size 64] [--steps 10] [--threads 0] [--image-size 128]

Trains the default `pretrain-vla` pair (the VLA and its language-only twin: width 192, depth 4, patch 16, two
heads of 4 positions over 16 codes, 16 instruction tokens) on random frames, instructions and codes for
--steps optimiser steps after two warm-up steps; counts the FLOPs of one step with torch's FlopCounterMode
(forward and backward) and measures fp32 matmul FLOP/s (2048x2048) in the same run. Reports samples_per_s and
mfu = model FLOP/s / matmul FLOP/s (target >= 0.30 on CPU). Frame reading is not included.
"""

from __future__ import annotations

import argparse
import json
import sys

import torch

from mfu import measure  # benchmarks/mfu.py (scripts run from their own folder)


def main(argv: list[str] | None = None) -> int:
    from wbvla_cli.training.loop import adamw
    from wbvla_cli.training.schedule import LoopConfig
    from wbvla_cli.vla.config import PretrainVlaConfig
    from wbvla_cli.vla.model import VlaArch, ce_loss
    from wbvla_cli.vla.train import Pair

    d = PretrainVlaConfig()
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--batch-size", type=int, default=d.batch_size)
    ap.add_argument("--steps", type=int, default=10)
    ap.add_argument("--threads", type=int, default=0)
    ap.add_argument("--image-size", type=int, default=128)
    ap.add_argument("--width", type=int, default=d.width)
    ap.add_argument("--depth", type=int, default=d.depth)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    if args.threads:
        torch.set_num_threads(args.threads)
    arch = VlaArch(image_size=args.image_size, patch=d.patch, width=args.width, depth=args.depth, heads=d.heads,
                   vocab=128, max_text=d.max_text, pad_id=0, head_tokens=(("mani", 4, 16), ("loco", 4, 16)))  # fmt: skip
    torch.manual_seed(0)
    model = Pair(arch, language_only=True)
    opt = adamw(model, LoopConfig(steps=1, lr=1e-4))
    B = args.batch_size
    images = torch.randint(0, 255, (B, args.image_size, args.image_size, 3), dtype=torch.uint8)
    text = torch.randint(2, 128, (B, d.max_text))
    codes = {"mani": torch.randint(0, 16, (B, 4)), "loco": torch.randint(0, 16, (B, 4))}

    def step() -> None:
        out = model(images, text, codes)
        loss = sum(ce_loss(v, codes) for v in out.values())
        opt.zero_grad()
        loss.backward()  # type: ignore[union-attr]
        opt.step()

    out = {
        "batch_size": B,
        "image_size": args.image_size,
        "params_vla": sum(p.numel() for p in model.vla.parameters()),
        **measure(step, args.steps, B),
    }
    print(json.dumps(out) if args.json else json.dumps(out, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
