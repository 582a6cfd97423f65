"""`wbvla finetune`: LoRA and the action decoder on task demonstrations; the result is a task-suite policy."""

from __future__ import annotations

from pathlib import Path

from wbvla_cli.cli.common import stage_command
from wbvla_cli.finetune.stage import FinetuneStage
from wbvla_cli.stage import Option

finetune = stage_command(
    FinetuneStage(),
    [
        Option(
            "vla", "--vla", "A pretrain-vla run, or none (the same VLA from scratch: the w/o-LAM ablation)."
        ),
        Option(
            "data",
            "--data",
            "Demonstration stores (or collect-ego runs); several may follow one --data.",
            type=list[Path],
        ),  # fmt: skip
        Option("lora_rank", "--lora-rank", "LoRA rank on the VLA (0: full finetuning)."),
        Option("lora_alpha", "--lora-alpha", "LoRA alpha."),
        Option("lora_targets", "--lora-target", "Linear layers of the VLA given LoRA adapters. Repeatable."),
        Option("export", "--export", "merged (LoRA folded into the weights) or adapter (kept apart)."),
        Option("use_state", "--state/--no-state", "The decoder reads the robot state s_t."),
        Option(
            "gripper_state",
            "--gripper-state/--no-gripper-state",
            "s_t also holds the measured gripper joints.",
        ),
        Option(
            "height_state",
            "--height-state/--no-height-state",
            "s_t holds the measured pelvis height.",
        ),
        Option(
            "height_classes",
            "--height-classes/--height-regression",
            "Classify h* over the demonstrations' stance levels (executed: the most likely level).",
        ),
        Option(
            "height_weight", "--height-weight", "Weight of the h* level cross-entropy (--height-classes)."
        ),
        Option(
            "time_state",
            "--time-state/--no-time-state",
            "s_t also holds the seconds since the instruction.",
        ),
        Option(
            "time_log",
            "--time-log",
            "s_t also holds log(1 + t/S): the clock resolved in its first seconds (needs --time-state; 0: off).",
        ),
        Option(
            "command_state",
            "--command-state/--no-command-state",
            "s_t also holds the locomotion flags executed since the instruction, summed per axis.",
        ),
        Option("chunk", "--chunk", "Actions predicted per 10 Hz tick (temporal ensembling at execution)."),
        Option(
            "ensemble",
            "--ensemble",
            "Temporal-ensembling decay m: weights exp(-m i), i = 0 the oldest prediction.",
        ),
        Option("decoder_width", "--decoder-width", "Width of the action decoder."),
        Option("grip_weight", "--grip-weight", "Weight of the gripper open/closed cross-entropy."),
        Option("grip_lead", "--grip-lead", "Label each gripper closing this many 10 Hz steps early."),
        Option("shift", "--shift", "Shift training images by up to this many pixels (0: off)."),
        Option("color", "--color", "Jitter training images' brightness and contrast by up to this (0: off)."),
        Option("flag_weight", "--flag-weight", "Weight of the locomotion-flag cross-entropy."),
        Option(
            "flag_balance",
            "--flag-balance",
            "Weight each flag class by its frequency^-P in the demos (0: off, 1: balanced).",
        ),
        Option(
            "latent_weight",
            "--latent-weight",
            "Keep the latent-action cross-entropy with this weight (0: off).",
        ),
        Option(
            "scene_weight",
            "--scene-weight",
            "Weight of the auxiliary scene-pose L1 (the demos' recorded scene_pose; 0: off).",
        ),
        Option(
            "keyframe_weight",
            "--keyframe-weight",
            "Steps where the demo starts a step, turn, squat or grasp weigh 1 + this (0: off).",
        ),
        Option(
            "scene_input",
            "--scene-input/--no-scene-input",
            "The decoder reads the scene head's own estimate beside s_t (needs --scene-weight).",
        ),
        Option(
            "scene_views",
            "--scene-views",
            "Render this many labelled views per task off the demos' paths for the scene head (0: off).",
        ),
        Option("views_seed", "--views-seed", "Layout seed of the scene views (held-out views: seed + 1)."),
        Option("steps", "--steps", "Optimiser steps."),
        Option("minutes", "--minutes", "Stop after this many minutes."),
        Option("batch_size", "--batch-size", "Global batch (all processes)."),
        Option("lr", "--lr", "Peak learning rate."),
        Option("width", "--width", "--vla none: transformer width."),
        Option("depth", "--depth", "--vla none: transformer blocks."),
        Option("heads", "--heads", "--vla none: attention heads."),
        Option("patch", "--patch", "--vla none: image patch side."),
        Option("stem", "--stem", "--vla none: patch (ViT patch embedding) or conv (a convolutional stem)."),
        Option("amp", "--amp", "auto (bf16 on CUDA), bf16 or off."),
        Option("threads", "--threads", "torch threads per process."),
        Option("checkpoint_every", "--checkpoint-every", "Steps between checkpoints."),
        Option("val_every", "--val-every", "Steps between held-out evaluations."),
    ],
)
