"""What every subcommand shares: the common options, config layering, run creation or resume,
progress bars, the final JSON object, and one-line errors."""

from __future__ import annotations

import dataclasses
import json
import sys
from collections.abc import Callable, Iterator, Mapping
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any, TypeVar

import typer
from rich.console import Console
from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    TextColumn,
    TimeElapsedColumn,
    TimeRemainingColumn,
)

from wbvla_cli import config as cfgmod
from wbvla_cli.errors import ConfigError, RunError
from wbvla_cli.runs import Run, validate_name

C = TypeVar("C")

# ----------------------------------------------------------------- options
RunsRoot = Annotated[
    Path, typer.Option("--runs-root", help="Root of the run directories.", show_default=True)
]
Name = Annotated[str | None, typer.Option("--name", help="Run name (the directory is <stamp>-<name>).")]
Resume = Annotated[
    Path | None, typer.Option("--resume", help="Continue an incomplete run from its last checkpoint.")
]
Seed = Annotated[int | None, typer.Option("--seed", help="Random seed.")]
Device = Annotated[str | None, typer.Option("--device", help="cpu, cuda or auto.")]
ConfigFile = Annotated[
    Path | None,
    typer.Option("--config", help="YAML or JSON file of options; command-line options override it."),
]
Quiet = Annotated[bool, typer.Option("--quiet", help="No progress bars or summaries.")]
Json = Annotated[bool, typer.Option("--json", help="Print exactly one JSON object on stdout at the end.")]


@dataclass
class Common:
    runs_root: Path = Path("runs")
    name: str | None = None
    resume: Path | None = None
    config: Path | None = None
    quiet: bool = False
    json: bool = False

    @property
    def show_progress(self) -> bool:
        return not self.quiet


@dataclass
class UI:
    """Console output for a stage: progress on stderr, so that --json leaves stdout clean."""

    common: Common
    console: Console = dataclasses.field(default_factory=lambda: Console(stderr=True))

    @contextmanager
    def progress(self, description: str, total: int) -> Iterator[Callable[[int], None]]:
        if not self.common.show_progress:
            yield _noop
            return
        columns = (
            TextColumn("[bold]{task.description}"),
            BarColumn(),
            MofNCompleteColumn(),
            TimeElapsedColumn(),
            TextColumn("eta"),
            TimeRemainingColumn(),
        )
        with Progress(*columns, console=self.console, transient=False) as prog:
            task = prog.add_task(description, total=total)
            yield lambda n: prog.advance(task, n)

    def info(self, message: str) -> None:
        if not self.common.quiet and not self.common.json:
            self.console.print(message)


def _noop(n: int = 1) -> None:
    return None


def resolve_device(device: str) -> str:
    if device not in ("cpu", "cuda", "auto"):
        raise ConfigError(f"--device must be cpu, cuda or auto (got {device!r})")
    if device == "cpu":
        return "cpu"
    import torch

    if torch.cuda.is_available():
        return "cuda"
    if device == "cuda":
        raise ConfigError("--device cuda: no CUDA device is available")
    return "cpu"


def build_config(cls: type[C], common: Common, overrides: Mapping[str, Any]) -> C:
    """Defaults < --config file < explicit command-line options (None means 'not given')."""
    file_values = cfgmod.load_file(common.config) if common.config else None
    return cfgmod.build(cls, file_values, overrides)


def start_run(
    stage: str,
    cls: type[C],
    common: Common,
    overrides: Mapping[str, Any],
    *,
    default_name: str,
    kind: str | None = None,
    check: Callable[[C], None] | None = None,
) -> tuple[Run, C, bool]:
    """Create a new run, or reopen ``--resume``'s with its stored config. Returns (run, config, resumed).

    ``check(config)`` runs before a new run directory is created (to load the robot, say), so that bad
    input leaves no run directory behind.
    """
    if common.resume is not None:
        info = Run.resumable(common.resume, stage)
        stored = cfgmod.build(cls, info.config)
        given = {k: v for k, v in overrides.items() if v is not None}
        if common.config:
            given = {**cfgmod.load_file(common.config), **given}
        stored_d = cfgmod.to_dict(stored)
        for k, v in given.items():
            key = k.replace("-", "_")
            new = cfgmod.to_dict(cfgmod.build(cls, info.config, {key: v}))[key]
            if new != stored_d.get(key):
                raise RunError(
                    f"--resume continues with the run's stored config: {key} is {stored_d.get(key)!r} there, not {v!r}"
                )
        return Run.resume(common.resume, stage), stored, True
    cfg = build_config(cls, common, overrides)
    name = validate_name(common.name or default_name)
    if check is not None:
        check(cfg)
    run = Run.create(common.runs_root, stage, name, cfgmod.to_dict(cfg), kind=kind)
    return run, cfg, False


def emit_json(obj: Mapping[str, Any]) -> None:
    sys.stdout.write(json.dumps(obj, default=lambda o: o.tolist() if hasattr(o, "tolist") else str(o)) + "\n")
    sys.stdout.flush()
