"""LAM training throughput and model FLOPs utilisation (MFU) on this machine.

    python benchmarks/lam_train.py --json [--batch-size 32] [--steps 10] [--threads 0]

Trains the default `train-lam` model (patch backbone, 128x128 frames) on random frames for --steps
optimiser steps after two warm-up steps, counts the FLOPs of one step with torch's FlopCounterMode
(forward and backward), and measures fp32 matmul FLOP/s (2048x2048) in the same run. Reports
samples_per_s and mfu = model FLOP/s / matmul FLOP/s (target >= 0.30 on CPU). Data loading is not
included; `train-lam` logs samples_per_s with it.
"""

from __future__ import annotations

import argparse
import json
import sys

import torch

from mfu import measure  # benchmarks/mfu.py (scripts run from their own folder)


def main(argv: list[str] | None = None) -> int:
    from wbvla_cli.lam.backbones import PatchBackbone
    from wbvla_cli.lam.config import TrainLamConfig
    from wbvla_cli.lam.model import LamArch, LatentActionModel, vq_loss

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--batch-size", type=int, default=TrainLamConfig.batch_size)
    ap.add_argument("--steps", type=int, default=10)
    ap.add_argument("--threads", type=int, default=0)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    if args.threads:
        torch.set_num_threads(args.threads)
    cfg = TrainLamConfig(data=("unused",))
    bb = PatchBackbone(cfg.image_size, cfg.patch)
    model = LatentActionModel(
        LamArch(
            bb.token_dim,
            bb.num_tokens,
            cfg.width,
            cfg.depth,
            cfg.decoder_depth,
            cfg.heads,
            cfg.latent_tokens,
            cfg.codebook_size,
            cfg.code_dim,
        )
    )
    opt = torch.optim.AdamW(model.parameters(), lr=1e-4)
    frames = torch.randint(0, 255, (2, args.batch_size, cfg.image_size, cfg.image_size, 3), dtype=torch.uint8)

    def step() -> None:
        x_t, x_tk = bb(frames[0]), bb(frames[1])
        loss = vq_loss(model(x_t, x_tk), x_tk)["loss"]
        opt.zero_grad()
        loss.backward()
        opt.step()

    out = {
        "batch_size": args.batch_size,
        "params": sum(p.numel() for p in model.parameters()),
        **measure(step, args.steps, args.batch_size),
    }
    print(json.dumps(out) if args.json else json.dumps(out, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
