"""cart-pushing (paper Sec. 4.1, App. B.1): grasp the handle of a heavy cart, 50 kg by default, with both
hands ("grab-handle"); push it forward several metres without lateral drift ("push-ahead": at least
``push_m`` = 2 m along its initial heading, lateral drift and heading change within bounds, still held)."""

from __future__ import annotations

import math

import numpy as np

from wbvla_cli.sim.scene import Prop
from wbvla_cli.tasks import teleop as T
from wbvla_cli.tasks.base import Task, colour, floor_colour, start_near_origin, wrap
from wbvla_cli.tasks.world import Layout, TaskWorld

PUSH_M = 2.0
MAX_DRIFT_M = 0.2
MAX_YAW_RAD = 0.2
WHEEL = 0.05


class CartPushing(Task):
    name = "cart-pushing"
    subgoals = ("grab-handle", "push-ahead")
    summary = "grasp the handle of a 50 kg cart with both hands and push it 2 m forward without lateral drift"
    variants = {
        "default": "a 50 kg cart (carton load included); handle at 0.75-0.78 m",
        "load-60kg": "App. C.6: 60 kg of barbell plates on the cart instead of the carton (110 kg in all)",
    }

    def layout(self, rng: np.random.Generator, variant: str, episode: int) -> Layout:
        hx, hy = 0.35, 0.32
        hz = float(rng.uniform(0.025, 0.04))  # handle height 2 wheel + 2 hz + 0.6
        mass = 110.0 if variant == "load-60kg" else 50.0
        word, rgba = colour(rng, ("grey", "blue", "green", "red"))
        handle_x = float(rng.uniform(0.33, 0.37))
        yaw = float(rng.uniform(-0.04, 0.04))
        cx, cy = handle_x + hx * math.cos(yaw), hx * math.sin(yaw) + float(rng.uniform(-0.02, 0.02))
        props = [Prop("cart", (cx, cy), yaw=yaw, size=(hx, hy, hz), mass=mass, rgba=rgba, name="cart")]
        z = WHEEL + 2 * hz + 0.6
        gp = {"cart": {"left": (-hx, 0.25, z), "right": (-hx, -0.25, z)}}
        return Layout(
            props=props,
            start=start_near_origin(rng),
            grasp_points=gp,
            instruction=f"grab the handle of the {word} cart with both hands and push it forward",
            max_seconds=40.0,
            info={"start_xy": (cx, cy), "start_yaw": yaw, "push_m": PUSH_M},
            floor_rgba=floor_colour(rng),
        )

    def _progress(self, world: TaskWorld) -> tuple[float, float, float]:
        info = world.layout.info
        x0, y0 = info["start_xy"]
        yaw0 = info["start_yaw"]
        p = world.body_pos("cart")
        dx, dy = p[0] - x0, p[1] - y0
        ahead = math.cos(yaw0) * dx + math.sin(yaw0) * dy
        lateral = -math.sin(yaw0) * dx + math.cos(yaw0) * dy
        return ahead, lateral, wrap(world.body_yaw("cart") - yaw0)

    def check(self, world: TaskWorld) -> tuple[bool, bool]:
        held = world.held_by("cart") == {"left", "right"}
        ahead, lateral, dyaw = self._progress(world)
        pushed = held and ahead >= PUSH_M and abs(lateral) <= MAX_DRIFT_M and abs(dyaw) <= MAX_YAW_RAD
        return held, pushed

    def script(self, world: TaskWorld) -> list:
        both = ("left", "right")

        def pre(w: TaskWorld, k: str) -> np.ndarray:
            return w.grasp_point("cart", k) + np.array([-0.07, 0.0, 0.04])

        return [
            T.Reach({k: (lambda w, k=k: pre(w, k)) for k in both}),
            T.Reach(
                {k: (lambda w, k=k: w.grasp_point("cart", k) + np.array([-0.02, 0.0, 0.0])) for k in both},
                speed=0.12,
                tol=0.015,
            ),  # fmt: skip
            T.Grip({k: 1.0 for k in both}),
            T.Walk(
                "x",
                lambda w: PUSH_M + 0.25 - self._progress(w)[0],
                tol=0.05,
                timeout=30.0,
                keep_heading=True,
                keep_line=True,
            ),
            T.Wait(1.0),
        ]
