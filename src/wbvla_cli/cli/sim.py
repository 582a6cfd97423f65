"""`wbvla sim`: stand and squat a robot under PD in the batched simulator (the foundation's demo)."""

from __future__ import annotations

import re
from pathlib import Path
from typing import Annotated

import typer

from wbvla_cli.cli import common as c


def sim(
    robot: Annotated[
        str | None, typer.Option("--robot", help="x2 (default), g1, or a robot spec YAML.")
    ] = None,
    motion: Annotated[str | None, typer.Option("--motion", help="stand, squat or stand-squat.")] = None,
    num_envs: Annotated[
        int | None, typer.Option("--num-envs", help="Environments simulated together.")
    ] = None,
    threads: Annotated[int | None, typer.Option("--threads", help="Simulation threads.")] = None,
    stand_s: Annotated[float | None, typer.Option("--stand-seconds", help="Standing phase (s).")] = None,
    squat_drop: Annotated[
        float | None, typer.Option("--squat-drop", help="Pelvis drop of the squat (m).")
    ] = None,
    randomize: Annotated[
        bool | None, typer.Option("--randomize/--no-randomize", help="Mild domain randomisation per env.")
    ] = None,
    video: Annotated[
        bool | None, typer.Option("--video/--no-video", help="Render the head-camera MP4.")
    ] = None,
    video_size: Annotated[int | None, typer.Option("--video-size", help="Square video side (px).")] = None,
    runs_root: c.RunsRoot = Path("runs"),
    name: c.Name = None,
    resume: c.Resume = None,
    seed: c.Seed = None,
    device: c.Device = None,
    config: c.ConfigFile = None,
    quiet: c.Quiet = False,
    json: c.Json = False,
) -> None:
    from wbvla_cli.sim.standsquat import SimDemoConfig, check, run_stand_squat

    common = c.Common(runs_root=runs_root, name=name, resume=resume, config=config, quiet=quiet, json=json)
    overrides = {
        "robot": robot,
        "motion": motion,
        "num_envs": num_envs,
        "threads": threads,
        "stand_s": stand_s,
        "squat_drop_m": squat_drop,
        "randomize": randomize,
        "video": video,
        "video_size": video_size,
        "seed": seed,
        "device": device,
    }
    if device is not None:
        c.resolve_device(device)
    # check= loads the robot and solves the squat before a run directory exists: bad input leaves nothing behind
    default_name = re.sub(r"[^A-Za-z0-9_.-]", "_", Path(robot).stem if robot else "x2")[:32] or "run"
    run, cfg, resumed = c.start_run(
        "sim",
        SimDemoConfig,
        common,
        overrides,
        default_name=default_name,
        check=check,
    )
    ui = c.UI(common)
    summary = run_stand_squat(run, cfg, ui, resumed)
    run.finish(summary)
    if json:
        c.emit_json({"run_dir": str(run.path), **summary})
    else:
        ui.info(
            f"[green]done[/green] {run.path}: falls={summary['falls']}"
            + (f" squat depth={summary['squat_depth_m_min']:.3f} m" if "squat_depth_m_min" in summary else "")
        )
