"""pick-place with the start-pose and height variants of App. C.1: the robot starts away from a table,
walks to it, grasps a snack bag with its right hand ("grasp-bag") and puts it into a basket on the floor
beside the table ("place-basket").

Training distribution (variant ``default``, App. C.1's data collection): start 1.0-1.25 m from the table
edge, lateral offset 0-0.5 m either side, heading offset 0-60 degrees either side, table height 60, 45 or
25 cm. An evaluation variant fixes one factor at a tested value and keeps the others nominal (1.0 m, no
offset, facing the table, 60 cm), as the appendix does; on even-numbered episodes the table is recoloured.
"""

from __future__ import annotations

import math

import numpy as np

from wbvla_cli.sim.scene import Prop
from wbvla_cli.tasks import teleop as T
from wbvla_cli.tasks.base import (
    Task,
    clear_above,
    colour,
    floor_colour,
    in_base,
    released_in,
    scaled,
    table_colour,
    wrap,
)
from wbvla_cli.tasks.world import Layout, TaskWorld

SEEN_HEIGHTS = (60, 45, 25)
UNSEEN_HEIGHTS = (55, 40, 20)
NOMINAL = {"dist": 1.0, "lateral": 0.0, "heading": 0.0, "height": 0.60}
TRAINING_TABLE = (0.55, 0.38, 0.25, 1.0)


def _variants() -> dict[str, str]:
    v = {
        "default": "the training distribution of App. C.1 (start 1.0-1.25 m, offsets, headings, 60/45/25 cm)"
    }
    for d in ("1.0", "1.25", "1.5"):
        v[f"dist-{d}"] = f"start {d} m from the table edge (App. C.1 (1))"
    for side in ("left", "right"):
        for cm in (25, 50, 75):
            v[f"lateral-{side}-{cm}"] = f"start {cm} cm to the {side} of the bag (App. C.1 (2))"
    for side in ("left", "right"):
        for deg in (30, 45, 60):
            v[f"heading-{side}-{deg}"] = f"start turned {deg} degrees to the {side} (App. C.1 (3))"
    for cm in SEEN_HEIGHTS + UNSEEN_HEIGHTS:
        seen = "seen" if cm in SEEN_HEIGHTS else "unseen"
        v[f"height-{cm}"] = f"a {cm} cm table ({seen} in training; App. C.1 (4))"
    return v


def squat_for(table_h: float) -> float:
    """The stance-height drop the operator uses for a table height (m)."""
    return float(np.clip((0.62 - table_h) * 0.4, 0.0, 0.15))


# the bag is let go within this of the basket's centre (m, each axis): the basket's half-width less the bag's
# leaves 0.11 m; an operator watching a robot that drifts does not chase the centre to 3 cm
BASKET_TOL = 0.07
# the pelvis stays this far behind the basket's near side while the bag goes over it (m): the feet reach 0.15 m
# ahead of the pelvis, and a walking robot that steps into the basket (1 kg, on the floor) pushes it away
BASKET_CLEAR_X = 0.18
CLOSE_WITHIN = 0.03  # the hand is closed on the handle once this close (m; the grasp takes 0.05)
# the bag is let go once its bottom is this close above the basket's rim (m): 0.12 held a bag whose hand could not
# get that low (a squat short of h*) over the basket until the time ran out; a 0.25 m drop still lands inside
RELEASE_ABOVE = 0.25


class PickPlace(Task):
    name = "pick-place"
    subgoals = ("grasp-bag", "place-basket")
    summary = (
        "walk to a table from a varied start pose, grasp a snack bag and put it into a basket on the floor"
    )
    variants = _variants()

    def _start(self, rng: np.random.Generator, variant: str) -> dict[str, float]:
        p = dict(NOMINAL)
        if variant == "default":
            p["dist"] = float(rng.uniform(1.0, 1.25))
            p["lateral"] = float(rng.choice([-1, 1]) * rng.uniform(0.0, 0.5))
            p["heading"] = float(rng.choice([-1, 1]) * math.radians(rng.uniform(0.0, 60.0)))
            p["height"] = SEEN_HEIGHTS[int(rng.integers(3))] / 100
            return p
        kind, *rest = variant.split("-")
        if kind == "dist":
            p["dist"] = float(rest[0])
        elif kind == "lateral":
            p["lateral"] = (1 if rest[0] == "left" else -1) * int(rest[1]) / 100
        elif kind == "heading":
            p["heading"] = (1 if rest[0] == "left" else -1) * math.radians(int(rest[1]))
        elif kind == "height":
            p["height"] = int(rest[0]) / 100
        return p

    def layout(self, rng: np.random.Generator, variant: str, episode: int) -> Layout:
        s = self._start(rng, variant)
        table_h = s["height"]
        edge = 0.0  # the table's front edge is the x = 0 line; the robot starts at x = -dist
        recolour = variant == "default" or episode % 2 == 1
        table_rgba = table_colour(rng) if recolour else TRAINING_TABLE
        word, rgba = colour(rng, ("red", "yellow", "green", "blue", "white"))
        half = scaled(rng, (0.07, 0.1, 0.15), 0.06)
        bag_xy = (edge + 0.1 + float(rng.uniform(-0.02, 0.04)), float(rng.uniform(-0.12, 0.0)))
        b_half = (0.18, 0.22, 0.1)
        basket_xy = (
            edge + float(rng.uniform(0.02, 0.08)),
            -(0.45 + b_half[1] + float(rng.uniform(0.04, 0.1))),
        )
        props = [
            Prop("table", (edge + 0.3, 0.0), size=(0.3, 0.45, table_h / 2), rgba=table_rgba, name="table"),
            Prop(
                "paper_bag",
                bag_xy,
                yaw=float(rng.uniform(-0.2, 0.2)),
                z=table_h,
                size=half,
                mass=float(rng.uniform(0.15, 0.4)),
                rgba=rgba,
                name="bag",
            ),  # fmt: skip
            Prop("basket", basket_xy, size=b_half, name="basket"),
        ]
        # the robot's start: dist behind the edge, offset laterally from the bag, turned by the heading
        start = (edge - s["dist"], bag_xy[1] + 0.29 + s["lateral"], s["heading"])
        gp = {"bag": {"right": (0.0, 0.0, half[2] + 0.04)}}
        return Layout(
            props=props,
            start=start,
            grasp_points=gp,
            instruction=f"walk to the table, pick up the {word} snack bag and put it in the basket",
            max_seconds=60.0,
            info={"table_top": table_h, "bag_half": half, "basket_half": b_half, **s},
            floor_rgba=floor_colour(rng),
        )

    def check(self, world: TaskWorld) -> tuple[bool, bool]:
        info = world.layout.info
        p = world.body_pos("bag")
        bottom = p[2] - info["bag_half"][2]
        grasped = "right" in world.held_by("bag") and bottom > info["table_top"] + 0.03
        bh = info["basket_half"]
        placed = released_in(world, "bag", "basket", bh[:2]) and bottom < 2 * bh[2]
        return grasped, placed

    def script(self, world: TaskWorld) -> list:
        h = world.h_nom
        info = world.layout.info
        drop = squat_for(info["table_top"])
        r = ("right",)

        def rel(w: TaskWorld, name: str, k: int, ref: str | None = None) -> float:
            a = w.to_base(w.body_pos(name))[k]
            b = w.to_base(w.hand_pos("right"))[k] if ref == "hand" else 0.0
            if ref is not None and ref != "hand":
                b = w.to_base(w.body_pos(ref))[k]
            return float(a - b)

        up = clear_above(info["table_top"] + 2 * info["bag_half"][2] + 0.16, back=0.0)
        face = (lambda w: wrap(0.0 - w.base_yaw), 0.1)  # the operator keeps the robot facing the table

        def approach(dy, dx, tol_x: float, tol_y: float = 0.03) -> list:
            """Sideways to ``dy`` = 0, then ahead to ``dx`` = 0, facing the table and holding the line."""
            return [T.Walk("y", dy, tol=tol_y, keep={"yaw": face}),
                    T.Walk("x", dx, tol=tol_x, keep={"yaw": face, "y": (dy, tol_y)})]  # fmt: skip

        bx, basket_top = info["basket_half"][0], 2 * info["basket_half"][2]

        def to_clear(w: TaskWorld) -> float:  # the walk that puts the pelvis BASKET_CLEAR_X behind the basket
            return rel(w, "basket", 0) - bx - BASKET_CLEAR_X

        def in_band(w: TaskWorld) -> float:  # the walk that keeps the pelvis 0-0.1 m behind that line
            e = to_clear(w)
            return min(e, 0.0) if e < 0.0 else max(e - 0.1, 0.0)

        def beside_basket() -> T.Walk:
            """Sideways until the bag is over the basket, never stepping into it, with both sticks at once: the
            heading squared to the table and the pelvis kept clear of the basket's near side, corrected as the
            side step goes. x2-lmo holding the bag out to its right sidesteps right at about 0.2 m/s whenever
            it steps, so turning or backing off first, one flag at a time, ran it 1-2 m past the basket; and it
            will not step left with the bag held out, so the walk never asks to go back: the arm does the
            rest."""
            hold = {"yaw": face, "x": (in_band, 0.04)}
            bag_over = T.RunOn(lambda w: rel(w, "basket", 1, "bag"), direction=-1.0)
            return T.Walk("y", bag_over, tol=0.03, keep=hold, together=True, max_correct_s=30.0)

        def to_basket(w: TaskWorld) -> list[float]:  # the hand's move that hangs the bag 5 cm over the basket
            b, bag = w.body_pos("basket"), w.body_pos("bag")
            return [
                float(b[0] - bag[0]),
                float(b[1] - bag[1]),
                basket_top + info["bag_half"][2] + 0.05 - float(bag[2]),
            ]

        def over(w: TaskWorld) -> bool:  # the bag inside the basket's outline and low enough to let go
            b, bag = w.body_pos("basket"), w.body_pos("bag")
            low = bag[2] - info["bag_half"][2] < basket_top + RELEASE_ABOVE
            return bool(low and np.all(np.abs((bag - b)[:2]) < BASKET_TOL))

        def at_handle(w: TaskWorld) -> bool:  # the hand at the bag's handle: the operator closes it now
            return bool(np.linalg.norm(w.hand_pos("right") - w.grasp_point("bag", "right")) < CLOSE_WITHIN)

        ready = {"left": in_base(0.12, 0.25, h + 0.2), "right": in_base(0.12, -0.25, h + 0.2)}
        return [
            T.Reach({k: (lambda w, k=k: ready[k](w)) for k in ("left", "right")}),
            T.Walk("yaw", lambda w: wrap(0.0 - w.base_yaw), tol=0.03),
            *approach(lambda w: rel(w, "bag", 1) + 0.25, lambda w: rel(w, "bag", 0) - 0.30, tol_x=0.03),
            T.Stance(lambda w: h - drop),
            T.Reach({"right": lambda w: up(w, "right")}),
            T.Reach({"right": lambda w: w.grasp_point("bag", "right") + np.array([0.0, 0.0, 0.08])}),
            T.Reach(
                {"right": lambda w: w.grasp_point("bag", "right") + np.array([0.0, 0.0, 0.02])},
                speed=0.1,
                tol=0.02,
                until=at_handle,  # closed as soon as the hand is there: lingering, it pushed the bag off
            ),
            T.Grip({"right": 1.0}),
            T.Carry((0.0, 0.0, 0.12), hands=r),
            T.Stance(lambda w: h),
            beside_basket(),
            T.Stance(lambda w: h - 0.12),
            # the arm reaches the rest, slowly: a quicker reach turned the squatting robot under it
            T.Carry(to_basket, hands=r, speed=0.08, tol=0.03, timeout=8.0, until=over),
            T.Grip({"right": 0.0}, hold=False),
            T.Carry((0.0, 0.0, 0.08), hands=r),
            T.Stance(lambda w: h),
            T.Wait(1.0),
        ]
