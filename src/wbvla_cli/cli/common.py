"""What every subcommand shares: the common options, config layering, run creation or resume,
progress bars, the final JSON object, and one-line errors."""

from __future__ import annotations

import dataclasses
import inspect
import json
import sys
import types
import typing
from collections.abc import Callable, Iterator, Mapping, Sequence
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
from wbvla_cli.stage import Context, Option, Result, Stage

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


def _nest(flat: Mapping[str, Any]) -> dict[str, Any]:
    """{"tasks.episodes": 3, "trials": None} -> {"tasks": {"episodes": 3}}; None (not given) is dropped."""
    out: dict[str, Any] = {}
    for key, value in flat.items():
        if value is None:
            continue
        *parents, leaf = key.split(".")
        d = out
        for p in parents:
            d = d.setdefault(p, {})
        d[leaf] = value
    return out


def start_run(stage: Stage[C], common: Common, overrides: Mapping[str, Any]) -> tuple[Run, C, bool, Any]:
    """Create a new run, or reopen ``--resume``'s with its stored config. Returns (run, config, resumed,
    prepared): ``stage.check(config)`` runs before a run directory is created or reopened, so that bad
    input leaves no run directory behind, and what it returns is ``prepared``."""
    cls = stage.config
    if common.resume is not None:
        info = Run.resumable(common.resume, stage.name)
        stored: C = cfgmod.build(cls, info.config)
        given = dict(overrides)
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
        prepared = stage.check(stored)
        return Run.resume(common.resume, stage.name), stored, True, prepared
    cfg: C = build_config(cls, common, overrides)
    name = validate_name(common.name or safe_name(stage.default_name(cfg)))
    prepared = stage.check(cfg)
    run = Run.create(common.runs_root, stage.name, name, cfgmod.to_dict(cfg), kind=stage.kind(cfg),
                     inputs=stage.inputs(cfg, prepared))  # fmt: skip
    return run, cfg, False, prepared


def safe_name(text: str, limit: int = 48) -> str:
    """A run name from free text (a robot spec path, say): unsafe characters become '_'."""
    out = "".join(ch if ch.isalnum() or ch in "-_." else "_" for ch in text)[:limit].lstrip("._-")
    return out or "run"


def finish(run: Run, result: Result, common: Common, ui: UI) -> None:
    """Complete the run with the result's summary, then print what the result says to print."""
    run.finish(result.summary)
    if common.json:
        emit_json({"run_dir": str(run.path), **result.json})
    elif not common.quiet:
        if result.table is not None:
            if isinstance(result.table, str):
                ui.console.print(result.table, soft_wrap=True, markup=False)
            else:
                ui.console.print(result.table)
        ui.info(f"[green]done[/green] {run.path}" + (f": {result.message}" if result.message else ""))
    for e in result.errors:
        print(f"error: {e}", file=sys.stderr)
    if result.exit_code:
        raise typer.Exit(result.exit_code)


def run_stage(stage: Stage[C], common: Common, given: Mapping[str, Any]) -> None:
    """The one way a stage runs: overrides, start (check first), run, finish, output."""
    overrides = _nest(stage.overrides(given))
    if stage.distributed:
        _run_distributed(stage, common, overrides)
        return
    run, cfg, resumed, prepared = start_run(stage, common, overrides)
    ui = UI(common)
    result = stage.run(run, cfg, Context(ui=ui, resumed=resumed, prepared=prepared, run_path=run.path))
    finish(run, result, common, ui)


def _run_distributed(stage: Stage[C], common: Common, overrides: dict[str, Any]) -> None:
    """Under torchrun: rank 0 checks and creates (or reopens) the run and hands its path and config to the
    other ranks; every rank runs; rank 0 alone finishes and prints. A rank-0 error stops every rank."""
    from wbvla_cli.training.distributed import init_distributed

    dist = init_distributed(str(overrides.get("device", "cpu")))
    if not dist.is_main:
        common = dataclasses.replace(common, quiet=True)
    payload: list[Any] = [None]
    err: BaseException | None = None
    run: Run | None = None
    prepared = None
    if dist.is_main:
        try:
            run, cfg, resumed, prepared = start_run(stage, common, overrides)
            payload = [(str(run.path), cfg, resumed)]
        except Exception as e:
            err = e
    dist.broadcast_objects(payload)
    if payload[0] is None:
        dist.close()
        if err is not None:
            raise err
        raise SystemExit(2)  # rank 0 reported the error
    run_path, cfg, resumed = payload[0]
    ui = UI(common)
    ctx = Context(ui=ui, resumed=resumed, prepared=prepared, dist=dist, run_path=Path(run_path))
    result = stage.run(run, cfg, ctx)  # type: ignore[arg-type]  # None off rank 0
    dist.barrier()
    try:
        if dist.is_main and run is not None:
            finish(run, result, common, ui)
    finally:
        dist.close()


# ----------------------------------------------------------------- declarative commands
COMMON_OPTIONS = ("runs_root", "name", "resume", "seed", "device", "config", "quiet", "json")
_COMMON_ANNOTATIONS: dict[str, tuple[Any, Any]] = {
    "runs_root": (RunsRoot, Path("runs")),
    "name": (Name, None),
    "resume": (Resume, None),
    "seed": (Seed, None),
    "device": (Device, None),
    "config": (ConfigFile, None),
    "quiet": (Quiet, False),
    "json": (Json, False),
}


def _field_type(cls: type, path: str) -> Any:
    tp: Any = cls
    for part in path.split("."):
        hints = typing.get_type_hints(tp)
        if part not in hints:
            raise TypeError(f"{cls.__name__} has no config field {path!r}")
        tp = hints[part]
    return tp


def _cli_type(tp: Any) -> tuple[Any, bool]:
    """The typer type for a config field's type, and whether the option repeats (a tuple or list field)."""
    origin, args = typing.get_origin(tp), typing.get_args(tp)
    if origin in (typing.Union, types.UnionType):
        rest = [a for a in args if a is not type(None)]
        if len(rest) == 1:
            return _cli_type(rest[0])
        return str, False
    if origin in (tuple, list):
        if origin is tuple and not (len(args) == 2 and args[1] is Ellipsis):
            return str, False  # a fixed-size tuple: the option parses a comma-separated string
        inner, _ = _cli_type(args[0] if args else str)
        return inner, True
    if origin is typing.Literal:
        return str, False
    if tp in (int, float, str, bool, Path):
        return tp, False
    return str, False


def stage_command(
    stage: Stage[Any],
    options: Sequence[Option],
    *,
    common: Sequence[str] = COMMON_OPTIONS,
    before: Callable[[dict[str, Any]], bool] | None = None,
) -> Callable[..., None]:
    """A typer command for ``stage``: one parameter per :class:`Option`, typed from its config field, plus
    the common options; it hands the parsed values to :func:`run_stage`. ``before(params)`` sees the raw
    parameters first and returns True when it handled the command itself (``collect-ego --inspect``)."""
    params: list[inspect.Parameter] = []
    annotations: dict[str, Any] = {}
    multi: dict[str, bool] = {}
    for o in options:
        tp = o.type if o.type is not None else (_field_type(stage.config, o.field) if o.field else str)
        base, many = _cli_type(tp)
        if typing.get_origin(tp) is list:  # an explicit list[...] type
            base, many = typing.get_args(tp)[0], True
        multi[o.param] = many
        ann = Annotated[list[base] | None if many else base | None, typer.Option(o.flag, help=o.help)]  # type: ignore[valid-type]
        params.append(
            inspect.Parameter(o.param, inspect.Parameter.KEYWORD_ONLY, default=None, annotation=ann)
        )
        annotations[o.param] = ann
    for c in common:
        ann, default = _COMMON_ANNOTATIONS[c]
        params.append(inspect.Parameter(c, inspect.Parameter.KEYWORD_ONLY, default=default, annotation=ann))
        annotations[c] = ann

    def command(**kw: Any) -> None:
        if before is not None and before(kw):
            return
        com = Common(runs_root=kw.get("runs_root", Path("runs")), name=kw.get("name"), resume=kw.get("resume"),
                     config=kw.get("config"), quiet=bool(kw.get("quiet")), json=bool(kw.get("json")))  # fmt: skip
        given: dict[str, Any] = {}
        for o in options:
            v = kw[o.param]
            if multi[o.param]:
                v = tuple(str(x) if isinstance(x, Path) else x for x in v) if v else None
            elif isinstance(v, Path):
                v = str(v)
            if v is not None and o.convert is not None:
                v = o.convert(v)
            given[o.field if o.field is not None else o.param] = v
        if "seed" in common:
            given["seed"] = kw.get("seed")
        if "device" in common:
            d = kw.get("device")
            given["device"] = resolve_device(d) if d is not None else None
        run_stage(stage, com, given)

    command.__signature__ = inspect.Signature(params)  # type: ignore[attr-defined]
    command.__annotations__ = annotations
    command.__name__ = stage.name.replace("-", "_")
    command.multi_value_flags = {o.flag for o in options if multi[o.param]}  # type: ignore[attr-defined]
    return command


def expand_multi_values(argv: list[str], flags: set[str]) -> list[str]:
    """``--video a.mp4 b.mp4 --fps 0`` -> ``--video a.mp4 --video b.mp4 --fps 0`` for repeatable options, so
    that a shell glob after one flag works. Values that start with '-' end the run of values."""
    out: list[str] = []
    i = 0
    while i < len(argv):
        tok = argv[i]
        flag, eq, val = tok.partition("=")
        if flag in flags:
            out.append(tok)
            i += 1
            if not eq:  # the flag's own value comes next
                if i < len(argv):
                    out.append(argv[i])
                    i += 1
            while i < len(argv) and not argv[i].startswith("-"):
                out += [flag, argv[i]]
                i += 1
            continue
        out.append(tok)
        i += 1
    return out


def emit_json(obj: Mapping[str, Any]) -> None:
    sys.stdout.write(json.dumps(obj, default=lambda o: o.tolist() if hasattr(o, "tolist") else str(o)) + "\n")
    sys.stdout.flush()
