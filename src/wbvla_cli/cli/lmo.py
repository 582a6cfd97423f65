"""`wbvla train-lmo` (PPO for the LMO lower-body controller) and `wbvla arm-motion` (the clip library)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from wbvla_cli.cli import common as c
from wbvla_cli.errors import ConfigError


def _stages(stage: int | None, stages: str | None) -> list[int] | None:
    if stage is None and stages is None:
        return None
    if stages is not None:
        try:
            out = [int(s) for s in stages.split(",") if s.strip()]
        except ValueError:
            raise ConfigError(
                f"--stages must be a comma-separated list such as 1,2 (got {stages!r})"
            ) from None
        if stage is not None and out != [stage]:
            raise ConfigError("give --stage or --stages, not both")
        return out
    return [int(stage)] if stage is not None else None


def train_lmo(
    robot: Annotated[
        str | None, typer.Option("--robot", help="x2 (default), g1, or a robot spec YAML.")
    ] = None,
    controller: Annotated[
        str | None,
        typer.Option("--controller", help="lmo, velocity, lmo-no-dir, lmo-no-stage1 or lmo-no-stage2."),
    ] = None,
    stage: Annotated[int | None, typer.Option("--stage", help="Train one stage (1 or 2).")] = None,
    stages: Annotated[str | None, typer.Option("--stages", help="Stages to chain, e.g. 1,2.")] = None,
    init: Annotated[
        Path | None, typer.Option("--init", help="A complete train-lmo run to start from.")
    ] = None,
    iterations: Annotated[int | None, typer.Option("--iterations", help="PPO iterations per stage.")] = None,
    iterations_stage2: Annotated[
        int | None,
        typer.Option(
            "--iterations-stage2", help="Stage II's iterations when chained (default: --iterations)."
        ),
    ] = None,
    num_envs: Annotated[
        int | None, typer.Option("--num-envs", help="Environments simulated together.")
    ] = None,
    threads: Annotated[int | None, typer.Option("--threads", help="Simulation threads.")] = None,
    arm_motion: Annotated[
        Path | None,
        typer.Option("--arm-motion", help="aligned_joints.h5-layout clips for Stage II (default: built in)."),
    ] = None,
    checkpoint_every: Annotated[
        int | None, typer.Option("--checkpoint-every", help="Iterations between checkpoints.")
    ] = None,
    runs_root: c.RunsRoot = Path("runs"),
    name: c.Name = None,
    resume: c.Resume = None,
    seed: c.Seed = None,
    device: c.Device = None,
    config: c.ConfigFile = None,
    quiet: c.Quiet = False,
    json: c.Json = False,
) -> None:
    from wbvla_cli.lmo.config import TrainLmoConfig

    common = c.Common(runs_root=runs_root, name=name, resume=resume, config=config, quiet=quiet, json=json)
    dev = c.resolve_device(device) if device is not None else None
    overrides = {
        "robot": robot,
        "controller": controller,
        "stages": _stages(stage, stages),
        "init": str(init) if init is not None else None,
        "iterations": iterations,
        "iterations_stage2": iterations_stage2,
        "num_envs": num_envs,
        "threads": threads,
        "arm_motion": str(arm_motion) if arm_motion is not None else None,
        "checkpoint_every": checkpoint_every,
        "seed": seed,
        "device": dev,
    }

    def check(cfg: TrainLmoConfig) -> None:
        from wbvla_cli.lmo.arm_motion import read_clip_file
        from wbvla_cli.lmo.train import check_init
        from wbvla_cli.robots import registry
        from wbvla_cli.runs import RunInfo

        spec = registry.get(cfg.robot)
        if cfg.arm_motion:
            read_clip_file(cfg.arm_motion, width=len(spec.arms))
        if cfg.init:
            check_init(RunInfo.load(cfg.init), cfg)
        if cfg.init is None and cfg.stages[0] == 2 and cfg.controller != "lmo-no-stage1":
            raise ConfigError(
                f"stage 2 of '{cfg.controller}' starts from a Stage I policy: pass --init RUN (or --stages 1,2)"
            )

    default_name = f"{robot or 'x2'}-{controller or 'lmo'}"
    default_name = "".join(ch if ch.isalnum() or ch in "-_." else "_" for ch in Path(default_name).name)[:48]
    run, cfg, resumed = c.start_run("train-lmo", TrainLmoConfig, common, overrides, default_name=default_name,
                                    kind=None, check=check)  # fmt: skip
    run.manifest["kind"] = cfg.controller
    from wbvla_cli.lmo.train import train

    ui = c.UI(common)
    summary = train(run, cfg, ui, resumed)
    run.finish(summary)
    if json:
        c.emit_json({"run_dir": str(run.path), **summary})
    else:
        final = summary["stages"][str(max(cfg.stages))].get("final", {})
        ui.info(
            f"[green]done[/green] {run.path}: {summary['env_steps']} env steps; "
            + ", ".join(f"{k}={v:.3g}" for k, v in final.items())
        )


def arm_motion(
    out: Annotated[Path, typer.Option("--out", help="File to write (aligned_joints.h5 layout).")],
    robot: Annotated[str, typer.Option("--robot", help="Robot whose arm joints the clips drive.")] = "x2",
    seed: Annotated[int, typer.Option("--seed", help="Generator seed.")] = 0,
    json: c.Json = False,
) -> None:
    """Write the built-in arm-motion clip library (reach, lift, carry, push, wave)."""
    from wbvla_cli.lmo.arm_motion import write_clip_file
    from wbvla_cli.lmo.env import default_clip_library
    from wbvla_cli.robots import registry
    from wbvla_cli.robots.model import compile_robot

    spec = registry.get(robot)
    lib = default_clip_library(spec, compile_robot(spec), seed)
    if out.parent and not out.parent.exists():
        raise ConfigError(f"--out directory does not exist: {out.parent}")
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
