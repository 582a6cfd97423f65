"""Synthetic sources of ``collect-ego --synthetic NAME``, behind one registry.

The data package knows its own generators (``loco``: MuJoCo rooms through a head-camera rig, ``mani``: arms
over a table); other packages register theirs (the task suite registers ``teleop``, its scripted
demonstrations), so that ``data`` never imports them. A source names its generator by ``module:callable``
so that spawned worker processes can build it without the registry.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from wbvla_cli.errors import ConfigError


@dataclass(frozen=True)
class SyntheticSource:
    name: str
    generator: (
        str  # "module:factory"; factory(config dict, seed) -> an object with clip(index) -> SegmentData
    )
    settings: Callable[[Any], dict[str, Any]]  # CollectConfig -> the generator's config dict
    domain: str  # the clip store domain of its clips (loco, mani, task)
    label: str = (
        "synthetic {synthetic} clips"  # the progress bar's text, formatted with the CollectConfig's fields
    )
    check: Callable[[Any], None] | None = None  # CollectConfig -> raise ConfigError before any run exists
    summarise: Callable[[Any, Any], dict[str, Any]] | None = None  # (run, store) -> extra summary keys


_SOURCES: dict[str, SyntheticSource] = {}


def register(source: SyntheticSource) -> None:
    _SOURCES[source.name] = source


def get(name: str) -> SyntheticSource:
    if name not in _SOURCES:
        from wbvla_cli.config import suggest

        raise ConfigError(
            f"--synthetic must be one of {', '.join(sorted(_SOURCES))} (got {name!r}){suggest(name, _SOURCES)}"
        )
    return _SOURCES[name]


def names() -> tuple[str, ...]:
    return tuple(sorted(_SOURCES))


def build(generator: str, settings: dict[str, Any], seed: int):
    module, _, attr = generator.partition(":")
    return getattr(importlib.import_module(module), attr)(settings, seed)


# ------------------------------------------------------------------ the data package's own sources
def _loco_generator(settings: dict[str, Any], seed: int):
    from wbvla_cli.data.synth_loco import LocoGenerator, LocoSynthConfig

    return LocoGenerator(LocoSynthConfig(**settings), seed)


def _mani_generator(settings: dict[str, Any], seed: int):
    from wbvla_cli.data.synth_mani import ManiGenerator, ManiSynthConfig

    return ManiGenerator(ManiSynthConfig(**settings), seed)


def _fps(cfg) -> float:
    return cfg.fps if cfg.fps > 0 else 15.0


def _loco_settings(cfg) -> dict[str, Any]:
    from wbvla_cli.data import primitives as P

    return {"clip_seconds": cfg.clip_seconds or 3.0, "fps": _fps(cfg), "size": cfg.size,
            "primitives": tuple(P.normalize(p) for p in cfg.primitives)}  # fmt: skip


def _mani_settings(cfg) -> dict[str, Any]:
    return {"robot": cfg.robot, "clip_seconds": cfg.clip_seconds or 4.0, "fps": _fps(cfg), "size": cfg.size}


def _mani_check(cfg) -> None:
    from wbvla_cli.contracts import ARM_DOF
    from wbvla_cli.robots import registry

    robot = registry.get(cfg.robot)
    if len(robot.arms) != ARM_DOF:
        raise ConfigError(
            f"--synthetic mani needs two 7-joint arms; robot '{robot.name}' has {len(robot.arms)} arm joints"
        )


register(SyntheticSource("loco", f"{__name__}:_loco_generator", _loco_settings, "loco"))
register(SyntheticSource("mani", f"{__name__}:_mani_generator", _mani_settings, "mani", check=_mani_check))
