"""bag-packing (paper Sec. 4.1, App. B.1): grasp a paper bag on a table with both arms ("grasp-bags"),
sidestep to a carton on the floor, squat and place the bag inside ("move-squat")."""

from __future__ import annotations

import numpy as np

from wbvla_cli.sim.scene import Prop
from wbvla_cli.tasks import teleop as T
from wbvla_cli.tasks.base import (
    Task,
    clear_above,
    colour,
    floor_colour,
    outward,
    released_in,
    scaled,
    start_near_origin,
    table_colour,
)
from wbvla_cli.tasks.world import Layout, TaskWorld

CARTON_REACH_X = 0.37  # carton centre ahead of the pelvis (m) within the squatting arms' reach


class BagPacking(Task):
    name = "bag-packing"
    subgoals = ("grasp-bags", "move-squat")
    summary = "grasp a paper bag with both arms, sidestep to a carton, squat and place the bag inside"
    variants = {
        "default": "a brown or white paper bag, 0.3-0.8 kg; the carton 0.7-0.85 m to the left or right",
        "other-bag": "App. C.6: another bag of other appearance, size and weight (coloured, larger, 0.8-1.5 kg)",
    }

    def layout(self, rng: np.random.Generator, variant: str, episode: int) -> Layout:
        table_h = float(rng.uniform(0.70, 0.76))
        edge = float(rng.uniform(0.30, 0.34))
        if variant == "other-bag":
            word, rgba = colour(rng, ("red", "blue", "green", "yellow"))
            half = scaled(rng, (0.09, 0.175, 0.14), 0.06)
            mass = float(rng.uniform(0.8, 1.5))
        else:
            word, rgba = colour(rng, ("brown", "white"))
            half = scaled(rng, (0.08, 0.15, 0.12), 0.08)
            mass = float(rng.uniform(0.3, 0.8))
        bag_xy = (edge + half[0] + float(rng.uniform(0.02, 0.05)), float(rng.uniform(-0.03, 0.03)))
        side = 1 if rng.random() < 0.5 else -1
        c_half = (0.2, 0.25, float(rng.uniform(0.12, 0.16)))
        carton_xy = (
            bag_xy[0] - 0.08 + float(rng.uniform(-0.02, 0.02)),
            side * float(rng.uniform(0.72, 0.85)),
        )
        props = [
            Prop(
                "table", (edge + 0.3, 0.0), size=(0.3, 0.4, table_h / 2), rgba=table_colour(rng), name="table"
            ),
            Prop(
                "paper_bag",
                bag_xy,
                yaw=float(rng.uniform(-0.05, 0.05)),
                z=table_h,
                size=half,
                mass=mass,
                rgba=rgba,
                name="bag",
            ),  # fmt: skip
            Prop("carton", carton_xy, size=c_half, mass=3.0, name="carton"),
        ]
        gp = {
            "bag": {
                "left": (0.0, half[1] + 0.012, 0.2 * half[2]),
                "right": (0.0, -half[1] - 0.012, 0.2 * half[2]),
            }
        }
        where = "left" if side > 0 else "right"
        return Layout(
            props=props,
            start=start_near_origin(rng),
            grasp_points=gp,
            instruction=f"pick up the {word} paper bag with both hands, step {where} to the carton, squat and put the bag in it",
            max_seconds=45.0,
            info={"table_top": table_h, "bag_half": half, "carton_half": c_half, "side": side},
            floor_rgba=floor_colour(rng),
        )

    def check(self, world: TaskWorld) -> tuple[bool, bool]:
        info = world.layout.info
        p = world.body_pos("bag")
        bottom = p[2] - info["bag_half"][2]
        grasped = world.held_by("bag") == {"left", "right"} and bottom > info["table_top"] + 0.04
        ch = info["carton_half"]
        placed = released_in(world, "bag", "carton", ch[:2], 0.01) and bottom < 2 * ch[2] - 0.02
        return grasped, placed

    def script(self, world: TaskWorld) -> list:
        h = world.h_nom
        info = world.layout.info
        ch = info["carton_half"]
        both = ("left", "right")
        up = clear_above(info["table_top"] + 0.2 * info["bag_half"][2] + 0.02)
        return [
            T.Reach({k: (lambda w, k=k: up(w, k)) for k in both}),
            T.Reach({k: (lambda w, k=k: outward(w, "bag", k, 0.07)) for k in both}),
            T.Reach({k: (lambda w, k=k: w.grasp_point("bag", k)) for k in both}, speed=0.12),
            T.Grip({k: 1.0 for k in both}),
            T.Carry((0.0, 0.0, 0.10)),
            T.Walk(
                "y",
                lambda w: float(w.to_base(w.body_pos("carton"))[1] - w.to_base(w.body_pos("bag"))[1]),
                keep_heading=True,  # facing the table, as the operator keeps it (a side step may turn the robot)
            ),
            # a controller that drifts back while side-stepping ends with the carton out of the arms' reach in the
            # squat (x2-lmo: 0.47 m ahead, the hands reach 0.36): the operator steps in (a no-op within reach)
            T.Walk(
                "x",
                lambda w: max(0.0, float(w.to_base(w.body_pos("carton"))[0]) - CARTON_REACH_X),
                keep_heading=True,
            ),
            T.Stance(lambda w: h - 0.15),
            T.Carry(
                lambda w: (
                    *(w.body_pos("carton") - w.body_pos("bag"))[:2],
                    2 * ch[2] + 0.07 - (w.body_pos("bag")[2] - info["bag_half"][2]),
                )
            ),  # fmt: skip
            T.Grip({k: 0.0 for k in both}, hold=False),
            T.Carry(lambda w: (0.0, 0.0, 0.08), speed=0.15),
            T.Stance(lambda w: h),
            T.Wait(1.0),
        ]
