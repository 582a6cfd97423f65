"""box-loading (paper Sec. 4.1, App. B.1): squat and grasp a box on a low stand with both hands
("squat-grasp"); rise, turn to face a trolley and place the box on it ("rise-turn")."""

from __future__ import annotations

import math

import numpy as np

from wbvla_cli.sim.scene import Prop
from wbvla_cli.tasks import teleop as T
from wbvla_cli.tasks.base import (
    Task,
    colour,
    floor_colour,
    outward,
    released_in,
    scaled,
    start_near_origin,
    table_colour,
    wrap,
)
from wbvla_cli.tasks.world import Layout, TaskWorld

# box centre ahead of the pelvis (m) that both hands reach in the squat with margin; 0.31 rather than 0.33, as
# x2-lmo's pelvis settles 1.5-3.5 cm back in its squat (docs/tasks.md)
SQUAT_REACH_X = 0.31
# where the box goes down: on the deck by this much past its near edge, not over the deck's centre. The held box
# is about 0.4 m ahead of the pelvis, so with the box over the centre (0.3 m in) the robot would stand over the
# edge: the kinematic executor's legs do not collide, but a walking robot's push the trolley (on low-friction
# wheels) ahead of it.
PLACE_MARGIN = 0.04
# where the pelvis stops short of the trolley's near edge (m): the feet step up to 0.15 m ahead of it, and a
# walking robot that touches the trolley rolls it away; the arms carry the box the rest of the way
STAND_OFF = 0.25
# where the last reach aims: this far outside the grasp points, sideways, short of where the box's faces stop
# the hands (x2-lmo traced: 4 cm out). The reach still runs its time-out, but with less of the side error it
# cannot close in its solve the hands end lower and nearer the points (docs/tasks.md)
GRASP_STOP_M = 0.025
SQUARE_TOL = 0.06  # rad off square to the box before the hands go in (the box itself sits within 0.05)


class BoxLoading(Task):
    name = "box-loading"
    subgoals = ("squat-grasp", "rise-turn")
    summary = "squat and grasp a box with both hands, rise, turn to face a trolley and place the box on it"
    variants = {
        "default": "a cardboard box of paper bags, 2-4 kg, on a 0.43-0.47 m stand; the trolley to the left or right",
        "containers": "App. C.6: the box holds plastic containers instead (other colour, 4-6 kg)",
    }

    def layout(self, rng: np.random.Generator, variant: str, episode: int) -> Layout:
        stand_h = float(rng.uniform(0.43, 0.47))
        edge = float(rng.uniform(0.22, 0.25))
        half = scaled(rng, (0.14, 0.19, 0.11), 0.06)
        if variant == "containers":
            word, rgba = colour(rng, ("blue", "green", "white"))
            mass = float(rng.uniform(4.0, 6.0))
        else:
            word, rgba = colour(rng, ("brown", "yellow"))
            mass = float(rng.uniform(2.0, 4.0))
        box_xy = (edge + half[0] + float(rng.uniform(0.0, 0.02)), float(rng.uniform(-0.03, 0.03)))
        side = 1 if rng.random() < 0.5 else -1
        t_half = (0.32, 0.3, float(rng.uniform(0.24, 0.27)))  # deck top at 2 z: 0.48-0.54 m
        trolley_xy = (float(rng.uniform(0.0, 0.06)), side * float(rng.uniform(0.95, 1.05)))
        props = [
            Prop(
                "table",
                (edge + 0.25, 0.0),
                size=(0.25, 0.32, stand_h / 2),
                rgba=table_colour(rng),
                name="stand",
            ),
            Prop(
                "box",
                box_xy,
                yaw=float(rng.uniform(-0.05, 0.05)),
                z=stand_h,
                size=half,
                mass=mass,
                rgba=rgba,
                name="box",
            ),  # fmt: skip
            Prop("trolley", trolley_xy, size=t_half, name="trolley"),
        ]
        gx = -0.3 * half[0]  # the side faces' near half: in reach of a squatting robot
        gp = {"box": {"left": (gx, half[1] + 0.012, 0.0), "right": (gx, -half[1] - 0.012, 0.0)}}
        where = "left" if side > 0 else "right"
        return Layout(
            props=props,
            start=start_near_origin(rng),
            grasp_points=gp,
            instruction=f"squat and pick up the {word} box with both hands, stand up, turn {where} and put it on the trolley",
            max_seconds=45.0,
            info={"stand_top": stand_h, "box_half": half, "trolley_half": t_half, "side": side},
            floor_rgba=floor_colour(rng),
        )

    def check(self, world: TaskWorld) -> tuple[bool, bool]:
        info = world.layout.info
        p = world.body_pos("box")
        bottom = p[2] - info["box_half"][2]
        grasped = world.held_by("box") == {"left", "right"} and bottom > info["stand_top"] + 0.03
        th = info["trolley_half"]
        deck = world.body_pos("trolley")[2] - 0.04 + 2 * th[2]
        placed = released_in(world, "box", "trolley", th[:2]) and abs(bottom - deck) < 0.04
        return grasped, placed

    def script(self, world: TaskWorld) -> list:
        h = world.h_nom
        info = world.layout.info
        th = info["trolley_half"]
        both = ("left", "right")
        heading = info["side"] * math.pi / 2

        # the box wholly on the deck, its near side PLACE_MARGIN past the edge
        inset = info["box_half"][0] + PLACE_MARGIN

        def near_edge(w: TaskWorld) -> float:
            """How far the trolley's near edge is ahead of the pelvis (the robot faces its y side)."""
            return float(w.to_base(w.body_pos("trolley"))[0] - th[1])

        def ahead(w: TaskWorld) -> float:  # to where the pelvis stands off the trolley's near edge
            return near_edge(w) - STAND_OFF

        def reach_in(w: TaskWorld):  # the arms take the box the rest of the way over the deck, a little high
            dx = near_edge(w) + inset - float(w.to_base(w.body_pos("box"))[0])
            return (dx * math.cos(w.base_yaw), dx * math.sin(w.base_yaw), 0.02)

        def beside(w: TaskWorld) -> float:
            return float(w.to_base(w.body_pos("trolley"))[1] - w.to_base(w.body_pos("box"))[1])

        def down(w: TaskWorld):
            deck = w.body_pos("trolley")[2] - 0.04 + 2 * th[2]
            return (0.0, 0.0, deck + 0.02 - (w.body_pos("box")[2] - info["box_half"][2]))

        def beyond_reach(w: TaskWorld) -> float:  # how far the box is past a comfortable squatting reach
            return float(w.to_base(w.body_pos("box"))[0] - SQUAT_REACH_X)

        return [
            # an operator steps in first when the box is out of reach (a controller that squats short of h*
            # reaches less far down and forward); within tol of the reach it is a no-op
            T.Walk("x", beyond_reach, tol=0.03, keep_heading=True),
            # a controller that turned on the way in leaves one hand short of the box (at 0.15 rad, 3 cm): the
            # operator squares the robot to the box before the squat (a no-op for a square robot)
            T.Walk("yaw", lambda w: wrap(w.body_yaw("box") - w.base_yaw), tol=SQUARE_TOL, timeout=6.0),
            T.Stance(lambda w: h - 0.13),
            # a squeeze of both hands needs both at the box's faces: these reaches wait (stall_s 0) while the
            # hands creep the last centimetres in a squat the robot holds short of h*
            T.Reach(
                {k: (lambda w, k=k: outward(w, "box", k, 0.10) + np.array([0.0, 0.0, 0.14])) for k in both},
                stall_s=0.0,
            ),
            T.Reach({k: (lambda w, k=k: outward(w, "box", k, 0.09)) for k in both}, stall_s=0.0),
            T.Reach(
                {k: (lambda w, k=k: outward(w, "box", k, GRASP_STOP_M)) for k in both},
                speed=0.12,
                stall_s=0.0,
            ),
            T.Grip({k: 1.0 for k in both}),
            T.Carry((0.0, 0.0, 0.06)),
            T.Stance(lambda w: h),
            T.Carry((0.0, 0.0, 0.04)),
            T.Walk("yaw", lambda w: wrap(heading - w.base_yaw), tol=0.03),
            T.Walk(
                "x",
                ahead,
                tol=0.04,
                keep={"yaw": (lambda w: wrap(heading - w.base_yaw), 0.1), "y": (beside, 0.05)},
            ),
            T.Carry(reach_in, speed=0.1, timeout=3.0),
            T.Carry(down, speed=0.1, timeout=3.0),
            T.Grip({k: 0.0 for k in both}, hold=False),
            T.Reach(
                {k: (lambda w, k=k: outward(w, "box", k, 0.06) + np.array([0.0, 0.0, 0.05])) for k in both}
            ),
            T.Wait(1.0),
        ]
