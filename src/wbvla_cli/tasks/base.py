"""What a task is: a layout drawn per episode from a seed and a variant, two ordered subgoal detectors and a
teleoperation script. The robot starts at the origin facing +x unless the task says otherwise."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from wbvla_cli.tasks.world import Layout, TaskWorld

COLOURS = {
    "brown": (0.62, 0.45, 0.28),
    "white": (0.9, 0.9, 0.86),
    "red": (0.78, 0.16, 0.12),
    "green": (0.2, 0.6, 0.28),
    "blue": (0.16, 0.32, 0.78),
    "yellow": (0.9, 0.78, 0.16),
    "grey": (0.45, 0.45, 0.48),
    "black": (0.12, 0.12, 0.13),
}


class Task:
    name: str = ""
    subgoals: tuple[str, str] = ("", "")
    # variant name -> one-line description; "default" is the training distribution
    variants: dict[str, str] = {}
    summary: str = ""

    def layout(self, rng: np.random.Generator, variant: str, episode: int) -> Layout:
        raise NotImplementedError

    def check(self, world: TaskWorld) -> tuple[bool, bool]:
        """The two subgoal predicates at this instant (the episode runner applies the order)."""
        raise NotImplementedError

    def script(self, world: TaskWorld) -> list:
        raise NotImplementedError


def colour(rng: np.random.Generator, names: Sequence[str]) -> tuple[str, tuple[float, float, float, float]]:
    name = names[int(rng.integers(len(names)))]
    jitter = rng.uniform(-0.05, 0.05, 3)
    rgb = np.clip(np.asarray(COLOURS[name]) + jitter, 0, 1)
    return name, (float(rgb[0]), float(rgb[1]), float(rgb[2]), 1.0)


def scaled(
    rng: np.random.Generator, half: Sequence[float], spread: float = 0.1
) -> tuple[float, float, float]:
    s = rng.uniform(1 - spread, 1 + spread, 3)
    return (float(half[0] * s[0]), float(half[1] * s[1]), float(half[2] * s[2]))


def floor_colour(rng: np.random.Generator) -> tuple[float, float, float, float]:
    g = rng.uniform(0.3, 0.6, 3)
    return (float(g[0]), float(g[1]), float(g[2]), 1.0)


def table_colour(rng: np.random.Generator) -> tuple[float, float, float, float]:
    c = rng.uniform(0.3, 0.75, 3)
    return (float(c[0]), float(c[1]), float(c[2]), 1.0)


def wrap(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


def in_box(world: TaskWorld, point: np.ndarray, body: str, half_xy: Sequence[float], margin: float) -> bool:
    """Whether ``point`` lies within a body's footprint (its frame, shrunk by ``margin``)."""
    c, yaw = world.body_pos(body), world.body_yaw(body)
    dx, dy = point[0] - c[0], point[1] - c[1]
    lx = math.cos(yaw) * dx + math.sin(yaw) * dy
    ly = -math.sin(yaw) * dx + math.cos(yaw) * dy
    return abs(lx) <= half_xy[0] - margin and abs(ly) <= half_xy[1] - margin


def outward(world: TaskWorld, obj: str, hand: str, distance: float) -> np.ndarray:
    """A pre-grasp point: the grasp point moved ``distance`` away from the object's centre, horizontally."""
    gp = world.grasp_point(obj, hand)
    d = gp - world.body_pos(obj)
    d[2] = 0.0
    n = np.linalg.norm(d)
    return gp + (d / n * distance if n > 1e-6 else np.zeros(3))


def clear_above(z: float, back: float = 0.06):
    """A goal function: the hand's own position moved back and up (or down) to height ``z``, so a hand
    below a table top rises in front of its edge before it reaches over it."""

    def goal(world: TaskWorld, hand: str) -> np.ndarray:
        p = world.hand_pos(hand)
        c, s = math.cos(world.base_yaw), math.sin(world.base_yaw)
        return np.array([p[0] - back * c, p[1] - back * s, z])

    return goal


def in_base(x: float, y: float, z: float):
    """A goal function: a point fixed in the robot's heading frame (x ahead, y left of the pelvis, z above
    the floor), for ready poses that travel with the robot."""

    def goal(world: TaskWorld, hand: str | None = None) -> np.ndarray:
        p = world.base_pos
        c, s = math.cos(world.base_yaw), math.sin(world.base_yaw)
        return np.array([p[0] + c * x - s * y, p[1] + s * x + c * y, z])

    return goal


def start_near_origin(rng: np.random.Generator, jitter: float = 0.02) -> tuple[float, float, float]:
    """The robot's start: the origin facing +x, jittered by up to ``jitter`` metres."""
    return (float(rng.uniform(-jitter, jitter)), float(rng.uniform(-jitter, jitter)), 0.0)


def released_in(
    world: TaskWorld, obj: str, container: str, half_xy: Sequence[float], margin: float = 0.0
) -> bool:
    """An object let go of, inside a container's footprint and at rest (< 5 cm/s): the place predicates'
    common part (each task adds its height condition)."""
    p = world.body_pos(obj)
    return (
        not world.held_by(obj)
        and in_box(world, p, container, half_xy, margin)
        and float(np.linalg.norm(world.body_vel(obj))) < 0.05
    )
