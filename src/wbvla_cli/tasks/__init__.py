"""The simulated loco-manipulation task suite (paper Sec. 4.1, Table 2, App. B.1, C.1, C.6).

``get(name)`` returns a task; ``variant(name, v)`` checks a variant name. The tasks, their subgoals,
variants and success detectors are documented in docs/tasks.md.
"""

from __future__ import annotations

from wbvla_cli.errors import ConfigError
from wbvla_cli.tasks.bag_packing import BagPacking
from wbvla_cli.tasks.base import Task
from wbvla_cli.tasks.box_loading import BoxLoading
from wbvla_cli.tasks.cart_pushing import CartPushing
from wbvla_cli.tasks.pick_place import PickPlace

TASKS: dict[str, type[Task]] = {t.name: t for t in (BagPacking, BoxLoading, CartPushing, PickPlace)}


def names() -> tuple[str, ...]:
    return tuple(TASKS)


def get(name: str) -> Task:
    if name not in TASKS:
        from wbvla_cli.config import suggest

        raise ConfigError(
            f"unknown task '{name}'{suggest(name, tuple(TASKS))}; tasks: {', '.join(TASKS)}, all"
        )
    return TASKS[name]()


def check_variant(task: Task, variant: str) -> str:
    if variant not in task.variants:
        from wbvla_cli.config import suggest

        raise ConfigError(
            f"task {task.name} has no variant '{variant}'{suggest(variant, tuple(task.variants))}; "
            f"variants: {', '.join(task.variants)}"
        )
    return variant


# registers `collect-ego --synthetic teleop` with the data package's generator registry
from wbvla_cli.tasks import demos as _demos  # noqa: E402, F401
