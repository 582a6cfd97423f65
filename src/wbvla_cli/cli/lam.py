"""`wbvla train-lam` (VQ-VAE latent action models, torchrun-ready) and `wbvla rrg` (their RRG table)."""

from __future__ import annotations

from pathlib import Path

from wbvla_cli.cli.common import stage_command
from wbvla_cli.lam.stage import RrgStage, TrainLamStage
from wbvla_cli.stage import Option

train_lam = stage_command(
    TrainLamStage(),
    [
        Option("kind", "--kind", "loco, mani or shared."),
        Option(
            "data",
            "--data",
            "Clip stores (or collect-ego runs); several may follow one --data.",
            type=list[Path],
        ),
        Option("backbone", "--backbone", "patch (default) or dinov2."),
        Option(
            "backbone_path", "--backbone-path", "Local DINOv2 directory (Hugging Face format).", type=Path
        ),
        Option("steps", "--steps", "Optimiser steps."),
        Option("minutes", "--minutes", "Stop after this many minutes."),
        Option("batch_size", "--batch-size", "Global batch (all processes)."),
        Option("lr", "--lr", "Peak learning rate."),
        Option("latent_tokens", "--latent-tokens", "Latent tokens per action."),
        Option("codebook_size", "--codebook-size", "Codebook entries."),
        Option("code_dim", "--code-dim", "Codebook entry size."),
        Option("width", "--width", "Transformer width."),
        Option("depth", "--depth", "Encoder blocks."),
        Option("heads", "--heads", "Attention heads."),
        Option("decoder_depth", "--decoder-depth", "Decoder blocks."),
        Option("image_size", "--image-size", "Frame side (must match the stores)."),
        Option("patch", "--patch", "Patch side (patch backbone)."),
        Option("k_min_s", "--k-min", "Shortest frame gap (s)."),
        Option("k_max_s", "--k-max", "Longest frame gap (s)."),
        Option("codebook_weight", "--codebook-weight", "Weight of ||sg[z]-c||^2."),
        Option("commitment_weight", "--commitment-weight", "Weight of ||z-sg[c]||^2 (beta)."),
        Option("amp", "--amp", "auto (bf16 on CUDA), bf16 or off."),
        Option("threads", "--threads", "torch threads per process."),
        Option("checkpoint_every", "--checkpoint-every", "Steps between checkpoints."),
        Option("val_every", "--val-every", "Steps between validations."),
    ],
)

rrg = stage_command(
    RrgStage(),
    [
        Option("lams", "--lam", "A train-lam run, or NAME=RUN (repeat, or several after one --lam)."),
        Option("data", "--data", "Clip stores to evaluate on.", type=list[Path]),
        Option("split", "--split", "val (default), train or all."),
        Option("k_s", "--k", "Frame gap (s); default the LAM's mean gap."),
        Option("pairs_per_clip", "--pairs-per-clip", "Evaluation pairs per clip."),
    ],
    common=("runs_root", "name", "device", "config", "quiet", "json"),
)
