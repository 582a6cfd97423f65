"""`wbvla collect-ego`: egocentric and manipulation video into a clip store (and `--inspect STORE`)."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Annotated

import typer

from wbvla_cli.cli import common as c
from wbvla_cli.errors import ConfigError


def _intrinsics(text: str | None) -> tuple[float, float, float, float] | None:
    if text is None:
        return None
    try:
        vals = tuple(float(x) for x in text.split(","))
    except ValueError:
        vals = ()
    if len(vals) != 4 or not all(v > 0 for v in vals):
        raise ConfigError(f"--intrinsics must be fx,fy,cx,cy in source pixels (got {text!r})")
    return vals  # type: ignore[return-value]


def collect_ego(
    video: Annotated[
        list[Path] | None,
        typer.Option("--video", help="Video files or directories (mp4, mov, avi, mkv, webm)."),
    ] = None,
    camera: Annotated[
        int | None, typer.Option("--camera", help="Record from this OpenCV camera index.")
    ] = None,
    duration: Annotated[float | None, typer.Option("--duration", help="Camera recording length (s).")] = None,
    synthetic: Annotated[
        str | None,
        typer.Option(
            "--synthetic",
            help="loco (rooms, head-camera rig), mani (arms over a table) or teleop (task demonstrations).",
        ),
    ] = None,
    clips: Annotated[int | None, typer.Option("--clips", help="Synthetic clips to generate.")] = None,
    task: Annotated[
        str | None,
        typer.Option(
            "--task", help="--synthetic teleop: bag-packing, box-loading, cart-pushing, pick-place."
        ),
    ] = None,
    episodes: Annotated[
        int | None, typer.Option("--episodes", help="--synthetic teleop: episodes to record (default 50).")
    ] = None,
    variant: Annotated[
        str | None, typer.Option("--variant", help="--synthetic teleop: the task variant (default: default).")
    ] = None,
    executor: Annotated[
        str | None, typer.Option("--executor", help="--synthetic teleop: kinematic (default) or lmo:RUN.")
    ] = None,
    agibot: Annotated[Path | None, typer.Option("--agibot", help="An AgiBot World root to import.")] = None,
    inspect: Annotated[
        Path | None, typer.Option("--inspect", help="Summarise a clip store (a store, or a collect-ego run).")
    ] = None,
    out: Annotated[
        Path | None, typer.Option("--out", help="With --inspect: where to write the contact sheet PNG.")
    ] = None,
    fps: Annotated[
        float | None, typer.Option("--fps", help="Resample to N frames/s (0 keeps every frame).")
    ] = None,
    size: Annotated[
        int | None,
        typer.Option("--size", help="Short side after resizing, then a centre square crop (0 keeps)."),
    ] = None,
    labels: Annotated[
        Path | None, typer.Option("--labels", help="CSV or JSON rows of video, start, end, primitive.")
    ] = None,
    intrinsics: Annotated[
        str | None, typer.Option("--intrinsics", help="fx,fy,cx,cy of the source video in pixels.")
    ] = None,
    camera_pitch: Annotated[
        float | None,
        typer.Option("--camera-pitch", help="Assumed downward camera pitch for labelling (deg)."),
    ] = None,
    fov: Annotated[
        float | None,
        typer.Option("--fov", help="Assumed vertical field of view when intrinsics are unknown (deg)."),
    ] = None,
    clip_seconds: Annotated[
        float | None, typer.Option("--clip-seconds", help="Synthetic clip length (s).")
    ] = None,
    val_fraction: Annotated[
        float | None, typer.Option("--val-fraction", help="Share of clips in val.")
    ] = None,
    robot: Annotated[
        str | None, typer.Option("--robot", help="Robot of --synthetic mani (default x2).")
    ] = None,
    workers: Annotated[int | None, typer.Option("--workers", help="Synthetic generation processes.")] = None,
    runs_root: c.RunsRoot = Path("runs"),
    name: c.Name = None,
    resume: c.Resume = None,
    seed: c.Seed = None,
    config: c.ConfigFile = None,
    quiet: c.Quiet = False,
    json: c.Json = False,
) -> None:
    common = c.Common(runs_root=runs_root, name=name, resume=resume, config=config, quiet=quiet, json=json)
    ui = c.UI(common)
    if inspect is not None:
        _inspect(inspect, out, ui, json)
        return
    from wbvla_cli.data.collect import CollectConfig, check, run_collect

    sources = [x is not None and x != [] for x in (video, camera, synthetic, agibot)]
    if sum(sources) > 1:
        raise ConfigError("give one of --video, --camera, --synthetic or --agibot")
    mode = None
    if video:
        mode = "video"
    elif camera is not None:
        mode = "camera"
    elif synthetic is not None:
        mode = "synthetic"
    elif agibot is not None:
        mode = "agibot"
    if mode is None and resume is None and config is None:
        raise ConfigError("give one of --video, --camera, --synthetic, --agibot or --inspect")
    overrides = {
        "mode": mode,
        "videos": tuple(str(v) for v in video) if video else None,
        "camera": camera,
        "duration_s": duration,
        "synthetic": synthetic,
        "clips": episodes
        if episodes is not None
        else (50 if synthetic == "teleop" and clips is None else clips),
        "task": task,
        "variant": variant,
        "executor": executor,
        "agibot": str(agibot) if agibot is not None else None,
        "fps": fps,
        "size": size,
        "labels": str(labels) if labels is not None else None,
        "intrinsics": _intrinsics(intrinsics),
        "camera_pitch_deg": camera_pitch,
        "fovy_deg": fov,
        "clip_seconds": clip_seconds,
        "val_fraction": val_fraction,
        "robot": robot,
        "workers": workers,
        "seed": seed,
    }
    if episodes is not None and clips is not None:
        raise ConfigError("give --episodes (teleop) or --clips (loco, mani), not both")
    if synthetic != "teleop" and any(x is not None for x in (task, episodes, variant, executor)):
        raise ConfigError("--task, --episodes, --variant and --executor go with --synthetic teleop")
    default = {"video": "video", "camera": "camera", "agibot": "agibot"}.get(
        mode or "", f"teleop-{task}" if synthetic == "teleop" else f"synthetic-{synthetic}"
    )
    run, cfg, _resumed = c.start_run(
        "collect-ego",
        CollectConfig,
        common,
        overrides,
        default_name=default,
        kind=None,
        check=check,
    )
    run.manifest["kind"] = cfg.domain
    summary, outcome = run_collect(run, cfg, ui)
    failed = outcome.failed
    run.finish({**summary, "failed": failed})
    if json:
        c.emit_json(
            {
                "run_dir": str(run.path),
                "store": str(run.path / "store"),
                "clips": summary["clips"],
                "frames": summary["frames"],
                "failed": failed,
                **({"episodes": summary["episodes"]} if "episodes" in summary else {}),
            }
        )
    else:
        ui.info(
            f"[green]done[/green] {run.path}: {summary['clips']} clips, {summary['frames']} frames"
            + (f", [red]{len(failed)} failed[/red]" if failed else "")
        )
    if failed:
        for r in outcome.results:
            if r.status == "failed":
                print(f"error: {r.reason}", file=sys.stderr)
        raise typer.Exit(3)


def _inspect(path: Path, out: Path | None, ui: c.UI, as_json: bool) -> None:
    from wbvla_cli.data.collect import contact_sheet, inspect_table
    from wbvla_cli.data.store import ClipStore

    with ClipStore(path) as store:
        summary = store.summary()
        if as_json:
            c.emit_json(summary)
            return
        ui.console.print(inspect_table(store))
        ui.console.print(
            f"{summary['clips']} clips, {summary['frames']} frames, {summary['hours'] * 60:.1f} minutes, "
            f"{summary['sources']} sources"
        )
        target = out or Path(f"{store.path.parent.name or 'store'}-contact_sheet.png")
        if contact_sheet(store, target) is not None:
            ui.console.print(f"contact sheet: {target}")
