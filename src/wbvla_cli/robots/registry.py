"""The robot registry: built-in robots by name, user robots by spec-file path."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

from wbvla_cli.errors import RobotError
from wbvla_cli.robots import g1, x2
from wbvla_cli.robots.spec import RobotSpec

BUILTIN: dict[str, Callable[[], RobotSpec]] = {"x2": x2.spec, "g1": g1.spec}


def names() -> list[str]:
    return list(BUILTIN)


def get(name_or_path: str) -> RobotSpec:
    """A built-in robot by name, or a user robot from a YAML spec file."""
    if name_or_path in BUILTIN:
        spec = BUILTIN[name_or_path]()
        spec.check()
        return spec
    p = Path(name_or_path)
    if p.suffix.lower() in (".yaml", ".yml", ".json") or p.exists():
        if not p.is_file():
            raise RobotError(f"robot spec not found: {p}")
        from wbvla_cli.robots import user

        return user.load(p)
    from wbvla_cli.config import suggest

    raise RobotError(
        f"unknown robot '{name_or_path}'{suggest(name_or_path, BUILTIN)}; built-in: {', '.join(BUILTIN)},"
        " or pass a robot spec YAML"
    )
