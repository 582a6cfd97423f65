"""`wbvla train-lmo` (PPO for the LMO lower-body controller) and `wbvla arm-motion` (the clip library)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from wbvla_cli.cli import common as c
from wbvla_cli.cli.common import stage_command
from wbvla_cli.errors import ConfigError
from wbvla_cli.lmo.stage import TrainLmoStage
from wbvla_cli.stage import Option

train_lmo = stage_command(
    TrainLmoStage(),
    [
        Option("robot", "--robot", "x2 (default), g1, or a robot spec YAML."),
        Option("controller", "--controller", "lmo, velocity, lmo-no-dir, lmo-no-stage1 or lmo-no-stage2."),
        Option(None, "--stage", "Train one stage (1 or 2).", type=int),
        Option(None, "--stages", "Stages to chain, e.g. 1,2.", type=str),
        Option("init", "--init", "A complete train-lmo run to start from.", type=Path),
        Option("iterations", "--iterations", "PPO iterations per stage."),
        Option(
            "iterations_stage2",
            "--iterations-stage2",
            "Stage II's iterations when chained (default: --iterations).",
        ),
        Option("num_envs", "--num-envs", "Environments simulated together."),
        Option("threads", "--threads", "Simulation threads."),
        Option(
            "backend",
            "--backend",
            "mujoco (C MuJoCo, CPU threads; default) or warp (MuJoCo Warp: CUDA, else CPU).",
        ),
        Option(
            "arm_motion",
            "--arm-motion",
            "aligned_joints.h5-layout clips for Stage II (default: built in).",
            type=Path,
        ),  # fmt: skip
        Option("checkpoint_every", "--checkpoint-every", "Iterations between checkpoints."),
    ],
)


def arm_motion(
    out: Annotated[Path, typer.Option("--out", help="File to write (aligned_joints.h5 layout).")],
    robot: Annotated[str, typer.Option("--robot", help="Robot whose arm joints the clips drive.")] = "x2",
    seed: Annotated[int, typer.Option("--seed", help="Generator seed.")] = 0,
    from_demos: Annotated[
        list[Path] | None,
        typer.Option(
            "--from-demos", help="Teleop demonstration stores: their measured arm trajectories instead."
        ),
    ] = None,
    per_store: Annotated[
        int | None,
        typer.Option("--per-store", help="--from-demos: the first N episodes of each store.", min=1),
    ] = None,
    json: c.Json = False,
) -> None:
    """Write the built-in arm-motion clip library (reach, lift, carry, push, wave), or the arm trajectories of
    teleoperated task demonstrations (--from-demos), in the aligned_joints.h5 layout at 30 Hz."""
    from wbvla_cli.lmo.arm_motion import clips_from_demos, write_clip_file
    from wbvla_cli.lmo.env import default_clip_library
    from wbvla_cli.robots import registry
    from wbvla_cli.robots.model import compile_robot

    if out.parent and not out.parent.exists():
        raise ConfigError(f"--out directory does not exist: {out.parent}")
    spec = registry.get(robot)
    if from_demos:
        lib = clips_from_demos(list(from_demos), spec.name, len(spec.arms), per_store=per_store)
    else:
        lib = default_clip_library(spec, compile_robot(spec), seed)
    write_clip_file(out, lib)
    info = {
        "path": str(out),
        "clips": len(lib.clips),
        "frames": lib.frames,
        "fps": lib.fps,
        "joints": lib.width,
    }
    if json:
        c.emit_json(info)
    else:
        typer.echo(f"wrote {out}: {len(lib.clips)} clips, {lib.frames} frames at {lib.fps:g} Hz")


arm_motion.multi_value_flags = {"--from-demos"}  # type: ignore[attr-defined]  # a shell glob after one flag
