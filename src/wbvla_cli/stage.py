"""The stage contract: what every ``wbvla`` subcommand that writes a run directory is made of.

A stage is a small class over one frozen config dataclass::

    class TrainLamStage(Stage[TrainLamConfig]):
        name = "train-lam"                      # the subcommand, and runs/<name>/
        config = TrainLamConfig                 # typed, frozen, validate() raises ConfigError

        def check(self, cfg) -> Any:            # everything that can fail on bad input, before any run
            ...                                 # directory exists; what it returns reaches run() as prepared
        def run(self, run, cfg, ctx) -> Result:  # the work; writes artifacts through ``run``
            ...

The driver (:func:`wbvla_cli.cli.common.run_stage`) does the rest the same way for every stage: config
layering (defaults < ``--config`` < options), ``--resume`` against the stored config, ``check`` before
``Run.create``, ``Run.finish`` with the result's summary, and the closing output (one JSON object with
``--json``, else an optional table and one line). The command-line side is declared once per option
(:class:`Option`, naming the config field it fills), so a ``cli/`` module is a list of options.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, ClassVar, Generic, TypeVar

if TYPE_CHECKING:
    from wbvla_cli.runs import Run
    from wbvla_cli.training.distributed import DistContext

C = TypeVar("C")


@dataclass(frozen=True)
class Option:
    """One command-line option, declared once.

    ``field`` is the config field it fills: a dotted path into nested config dataclasses
    (``"tasks.episodes"``), or ``None`` for an option that the stage maps itself
    (:meth:`Stage.overrides`). The option's type comes from the field unless ``type`` is given; a tuple or
    list field makes a repeatable option that also takes several values after one flag
    (``--video clips/*.mp4``). ``convert`` turns the parsed value into the field's value.
    """

    field: str | None
    flag: str
    help: str
    type: Any = None
    convert: Callable[[Any], Any] | None = None
    name: str | None = None  # the parameter name when field is None (default: the flag without dashes)

    @property
    def param(self) -> str:
        if self.name:
            return self.name
        if self.field is not None:
            return self.field.replace(".", "__")
        return self.flag.lstrip("-").split("/")[0].replace("-", "_")


@dataclass
class Result:
    """What a stage's run returns.

    - ``summary``: recorded in the manifest (``manifest.json`` ``summary``);
    - ``json``: the object printed with ``--json`` (``run_dir`` is put first by the driver);
    - ``message``: the human closing line (after ``done <run_dir>:``), with ``table`` printed before it;
    - ``errors``: one-line problems printed as ``error: ...`` after the run completed, with ``exit_code``.
    """

    summary: Mapping[str, Any]
    json: Mapping[str, Any]
    message: str = ""
    table: Any = None
    errors: list[str] = field(default_factory=list)
    exit_code: int = 0


@dataclass
class Context:
    """What the driver hands ``run``: console output, whether this continues a run, what ``check``
    returned, and (for distributed stages) the process group."""

    ui: Any
    resumed: bool
    prepared: Any = None
    dist: DistContext | None = None
    run_path: Path | None = None  # the run directory, on every rank (``run`` is None off rank 0)


class Stage(Generic[C]):
    """Base of every stage; subclasses set ``name`` and ``config`` and implement :meth:`run`."""

    name: ClassVar[str]
    config: ClassVar[type]
    # True: the stage runs under torchrun; rank 0 creates the run, every rank runs, rank 0 finishes it
    distributed: ClassVar[bool] = False

    def overrides(self, given: Mapping[str, Any]) -> dict[str, Any]:
        """Map parsed options (field path -> value, ``None`` for not given; stage-only options under
        their parameter name) to config overrides. The default passes fields through."""
        return dict(given)

    def default_name(self, cfg: C) -> str:
        return self.name

    def kind(self, cfg: C) -> str | None:
        """The manifest's ``kind`` (what later stages select parents by)."""
        return None

    def check(self, cfg: C) -> Any:
        """Refuse bad input before any run directory exists; the return value reaches ``run``."""
        return None

    def inputs(self, cfg: C, prepared: Any) -> list[dict[str, Any]]:
        """The parents this run reads (runs opened with :func:`~wbvla_cli.runs.open_parent`, stores,
        exports, files), recorded in the new run's manifest ``inputs``."""
        return []

    def run(self, run: Run, cfg: C, ctx: Context) -> Result:
        raise NotImplementedError
