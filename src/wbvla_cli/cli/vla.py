"""`wbvla pretrain-vla`: the unified latent VLA (latent actions of both LAMs from image and instruction)."""

from __future__ import annotations

from pathlib import Path

from wbvla_cli.cli.common import stage_command
from wbvla_cli.stage import Option
from wbvla_cli.vla.stage import PretrainVlaStage

pretrain_vla = stage_command(
    PretrainVlaStage(),
    [
        Option(
            "lam_loco",
            "--lam-loco",
            "The locomotion LAM (a train-lam run of kind loco): labels c_loco.",
            type=Path,
        ),
        Option("lam_mani", "--lam-mani", "The manipulation LAM (kind mani): labels c_mani.", type=Path),
        Option(
            "lam_shared",
            "--lam-shared",
            "One shared LAM (kind shared) instead of both (the paper's ablation).",
            type=Path,
        ),  # fmt: skip
        Option(
            "data",
            "--data",
            "Clip stores (or collect-ego runs); several may follow one --data.",
            type=list[Path],
        ),
        Option("weights", "--weight", "STORE=W: sampling weight of a store (default: balanced). Repeatable."),
        Option("fractions", "--fraction", "STORE=F: share of a store's training clips used. Repeatable."),
        Option("stride", "--stride", "Frames between labelled pairs within a clip."),
        Option("backbone", "--backbone", "scratch (a small ViT trained here) or hf (a local VLM)."),
        Option(
            "backbone_path",
            "--backbone-path",
            "--backbone hf: a local Hugging Face VLM directory.",
            type=Path,
        ),
        Option("decoding", "--decoding", "auto, joint or autoregressive latent-code decoding."),
        Option(
            "language_only",
            "--language-only/--no-language-only",
            "Train the image-blanked baseline beside it.",
        ),
        Option("steps", "--steps", "Optimiser steps."),
        Option("minutes", "--minutes", "Stop after this many minutes."),
        Option("batch_size", "--batch-size", "Global batch (all processes)."),
        Option("lr", "--lr", "Peak learning rate."),
        Option("width", "--width", "Transformer width."),
        Option("depth", "--depth", "Transformer blocks."),
        Option("heads", "--heads", "Attention heads."),
        Option("patch", "--patch", "Image patch side."),
        Option(
            "stem", "--stem", "patch (a ViT patch embedding) or conv (a convolutional stem to the same grid)."
        ),
        Option("amp", "--amp", "auto (bf16 on CUDA), bf16 or off."),
        Option("threads", "--threads", "torch threads per process."),
        Option("checkpoint_every", "--checkpoint-every", "Steps between checkpoints."),
        Option("val_every", "--val-every", "Steps between held-out evaluations."),
    ],
)
