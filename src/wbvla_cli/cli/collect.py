"""`wbvla collect-ego`: egocentric and manipulation video into a clip store (and `--inspect STORE`)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import wbvla_cli.tasks  # noqa: F401  (registers --synthetic teleop, the task suite's demonstrations)
from wbvla_cli.cli import common as c
from wbvla_cli.data.collect import CollectStage
from wbvla_cli.errors import ConfigError
from wbvla_cli.stage import Option


def _intrinsics(text: str) -> tuple[float, float, float, float]:
    try:
        vals = tuple(float(x) for x in text.split(","))
    except ValueError:
        vals = ()
    if len(vals) != 4 or not all(v > 0 for v in vals):
        raise ConfigError(f"--intrinsics must be fx,fy,cx,cy in source pixels (got {text!r})")
    return vals  # type: ignore[return-value]


def _inspect_or_require_source(kw: dict[str, Any]) -> bool:
    """``--inspect STORE`` summarises a store instead of writing a run; otherwise a source must be given."""
    if kw.get("inspect") is not None:
        _inspect(kw["inspect"], kw.get("out"), c.UI(c.Common(quiet=bool(kw["quiet"]), json=bool(kw["json"]))),
                 bool(kw["json"]))  # fmt: skip
        return True
    given = [kw.get(k) for k in ("videos", "camera", "synthetic", "agibot")]
    if all(x is None or x == [] for x in given) and kw.get("resume") is None and kw.get("config") is None:
        raise ConfigError("give one of --video, --camera, --synthetic, --agibot or --inspect")
    return False


collect_ego = c.stage_command(
    CollectStage(),
    [
        Option(
            "videos",
            "--video",
            "Video files or directories (mp4, mov, avi, mkv, webm); a shell glob works.",
            type=list[Path],
        ),  # fmt: skip
        Option("camera", "--camera", "Record from this OpenCV camera index."),
        Option("duration_s", "--duration", "Camera recording length (s)."),
        Option(
            "synthetic",
            "--synthetic",
            "loco (rooms, head-camera rig), mani (arms over a table) or teleop (task demonstrations).",
        ),  # fmt: skip
        Option("clips", "--clips", "Synthetic clips to generate."),
        Option(
            "task",
            "--task",
            "--synthetic teleop: bag-packing, box-loading, cart-pushing, pick-place, or all (in turn).",
        ),
        Option(None, "--episodes", "--synthetic teleop: episodes to record (default 50).", type=int),
        Option("variant", "--variant", "--synthetic teleop: the task variant (default: default)."),
        Option("executor", "--executor", "--synthetic teleop: kinematic (default) or lmo:RUN."),
        Option(
            "arm_noise", "--arm-noise", "--synthetic teleop: arm-target noise (rad) executed, not recorded."
        ),
        Option(
            "loco_noise",
            "--loco-noise",
            "--synthetic teleop: chance per 0.8 s of a walk of a wrong flag executed, not recorded.",
        ),
        Option(
            "loco_noise_axes",
            "--loco-noise-axis",
            "--synthetic teleop: a flag --loco-noise may push (x, y or yaw; default all). Repeatable.",
        ),
        Option(
            "dagger",
            "--dagger",
            "--synthetic teleop: a finetune run that drives while the operator labels (DAgger).",
        ),
        Option(
            "dagger_beta",
            "--dagger-beta",
            "--synthetic teleop --dagger: the operator's share of the driving.",
        ),
        Option(
            "dagger_block_s", "--dagger-block", "--synthetic teleop --dagger: seconds per driver's block."
        ),
        Option("agibot", "--agibot", "An AgiBot World root to import.", type=Path),
        Option(None, "--inspect", "Summarise a clip store (a store, or a collect-ego run).", type=Path),
        Option(None, "--out", "With --inspect: where to write the contact sheet PNG.", type=Path),
        Option("fps", "--fps", "Resample to N frames/s (0 keeps every frame)."),
        Option("size", "--size", "Short side after resizing, then a centre square crop (0 keeps)."),
        Option("labels", "--labels", "CSV or JSON rows of video, start, end, primitive.", type=Path),
        Option(
            "intrinsics", "--intrinsics", "fx,fy,cx,cy of the source video in pixels.", convert=_intrinsics
        ),
        Option("camera_pitch_deg", "--camera-pitch", "Assumed downward camera pitch for labelling (deg)."),
        Option("fovy_deg", "--fov", "Assumed vertical field of view when intrinsics are unknown (deg)."),
        Option("clip_seconds", "--clip-seconds", "Synthetic clip length (s)."),
        Option("val_fraction", "--val-fraction", "Share of clips in val."),
        Option("robot", "--robot", "Robot of --synthetic mani (default x2)."),
        Option("workers", "--workers", "Synthetic generation processes."),
    ],
    common=("runs_root", "name", "resume", "seed", "config", "quiet", "json"),
    before=_inspect_or_require_source,
)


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
