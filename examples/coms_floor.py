"""What an idealised robot of this mass, height and sole size scores under the CoM-sway protocol.

    python examples/coms_floor.py [--robot x2] [--trials 200] [--seed 0] [--out FILE.json]

The CoM-sway protocol (paper App. B.4, ``evaluation/protocols.py``) pushes the torso with forces drawn up to
150 N and held 0.2 s about every 2.5 s: an impulse that depends on nothing but the protocol, acting on a mass
that depends on the robot. This script asks what that costs before any controller is involved. The robot is a
linear inverted pendulum of the model's mass and standing CoM height (``x'' = w^2 (x - p) + F / m``), with
perfect sensing, no delay and a centre of pressure ``p`` placed anywhere inside the soles' footprint
(measured from the model's foot collision geoms in the default standing pose) by divergent-component feedback
(``p = xi + k (xi - foot) / w``, saturated at the footprint). Strategies, each on the protocol's push schedule
(the same draws as ``PushSchedule``: uniform magnitude and direction, the interval's jitter):

- ``ankle``: the footprint never moves. A push whose divergent component leaves the footprint cannot be stood
  through; the trials with no such push give the sway of a robot that never needs to step.
- ``step``: a capture step, the footprint moved to where the divergent component is after a swing time, then
  the footprint walked back to where the trial began at a return speed (the reference controllers' cruise is
  0.3 m/s), as the station keeper does at run time.

The sway is the protocol's (RMS distance of the horizontal CoM from its mean over the measured 20 s). Prints
one JSON object; no file is written unless ``--out``.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "src"))

G = 9.81


def robot_constants(name: str) -> dict[str, float]:
    """Mass, standing CoM height and the soles' footprint about the CoM, from the robot's model."""
    import mujoco

    from wbvla_cli.robots import registry
    from wbvla_cli.robots.posture import standing_qpos
    from wbvla_cli.sim.scene import build_scene

    spec = registry.get(name)
    scene = build_scene(spec)
    m = scene.model
    d = mujoco.MjData(m)
    d.qpos[:] = standing_qpos(scene)
    mujoco.mj_forward(m, d)
    pelvis = m.body(spec.pelvis).id
    com = d.subtree_com[pelvis]
    feet = {m.body(f).id for f in spec.feet}
    corners = []
    for g in range(m.ngeom):
        b = int(m.geom_bodyid[g])
        while b not in feet and b != 0:
            b = int(m.body_parentid[b])
        if b == 0 or not (m.geom_contype[g] or m.geom_conaffinity[g]):
            continue
        c, h = m.geom_aabb[g, :3], m.geom_aabb[g, 3:]
        for sx in (-1, 1):
            for sy in (-1, 1):
                for sz in (-1, 1):
                    local = c + h * np.array([sx, sy, sz])
                    corners.append(d.geom_xpos[g] + d.geom_xmat[g].reshape(3, 3) @ local)
    if not corners:
        raise SystemExit(f"error: robot '{name}' has no collision geoms on its feet {spec.feet}")
    p = np.array(corners)
    sole = p[p[:, 2] < p[:, 2].min() + 0.01, :2] - com[:2]  # the corners on the floor
    return {
        "mass_kg": float(m.body_subtreemass[pelvis]),
        "com_height_m": float(com[2] - p[:, 2].min()),
        "sole_x_min": float(sole[:, 0].min()),
        "sole_x_max": float(sole[:, 0].max()),
        "sole_y_min": float(sole[:, 1].min()),
        "sole_y_max": float(sole[:, 1].max()),
    }


def simulate(rc: dict[str, float], cfg, trials: int, seed: int, *, step: bool, swing_s: float = 0.3,
             return_speed: float = 0.3, mass_scale: float = 1.0, k: float = 3.0, dt: float = 0.002) -> dict:  # fmt: skip
    """The protocol's pushes on ``trials`` idealised pendulums at once; returns the sway statistics."""
    rng = np.random.default_rng(seed)
    mass = rc["mass_kg"] * mass_scale
    w = np.sqrt(G / rc["com_height_m"])
    lo = np.array([rc["sole_x_min"], rc["sole_y_min"]])
    hi = np.array([rc["sole_x_max"], rc["sole_y_max"]])
    n, steps_total = trials, int(round(cfg.duration_s / dt))
    c, v, foot = np.zeros((n, 2)), np.zeros((n, 2)), np.zeros((n, 2))
    nxt = rng.uniform(0.0, cfg.push_interval_s, n)
    end = np.full(n, -1.0)
    force = np.zeros((n, 2))
    touchdown = np.full(n, np.inf)  # a capture step in flight lands then
    needs_step = np.zeros(n, bool)
    n_steps = np.zeros(n, int)
    trace = np.zeros((steps_total, n, 2))
    for i in range(steps_total):
        t = i * dt
        start = t >= nxt
        if start.any():
            ang = rng.uniform(0, 2 * np.pi, n)
            mag = rng.uniform(0, cfg.push_force_n, n)
            force[start] = (mag[:, None] * np.stack([np.cos(ang), np.sin(ang)], 1))[start]
            end[start] = t + cfg.push_duration_s
            nxt[start] = (
                t + cfg.push_interval_s + rng.uniform(-cfg.push_jitter_s, cfg.push_jitter_s, n)[start]
            )
        xi = c + v / w
        outside = np.any((xi - foot < lo) | (xi - foot > hi), axis=1)
        needs_step |= outside
        if step:
            lift = outside & ~np.isfinite(touchdown)
            touchdown[lift] = t + swing_s
            land = t >= touchdown
            foot[land] = xi[land]  # the footprint centred on the divergent component (the CoM's projection)
            n_steps += land
            touchdown[land] = np.inf
            walk = ~np.isfinite(touchdown) & ~land
            dist = np.linalg.norm(foot, axis=1)
            move = np.minimum(1.0, return_speed * dt / np.maximum(dist, 1e-9))
            foot[walk] -= foot[walk] * move[walk, None]
        p = np.clip(xi + k * (xi - foot) / w, foot + lo, foot + hi)
        f = np.where((t < end)[:, None], force, 0.0)
        v = v + (w * w * (c - p) + f / mass) * dt
        c = c + v * dt
        trace[i] = c
    dev = trace - trace.mean(axis=0, keepdims=True)
    sway = np.sqrt(np.mean(np.sum(dev**2, axis=2), axis=0))
    fell = np.linalg.norm(c - foot, axis=1) > 0.5
    keep = ~needs_step if not step else ~fell
    return {
        "sway_mean": round(float(sway[keep].mean()), 4) if keep.any() else None,
        "sway_std": round(float(sway[keep].std()), 4) if keep.any() else None,
        "trials": int(n),
        "trials_needing_a_step": int(needs_step.sum()),
        "capture_steps_per_trial": round(float(n_steps.mean()), 2) if step else 0.0,
        "fell": int(fell.sum()) if step else None,
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--robot", default="x2")
    ap.add_argument("--trials", type=int, default=200)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", type=Path)
    a = ap.parse_args(argv)
    if a.trials < 1:
        print("error: --trials must be >= 1", file=sys.stderr)
        return 2
    from wbvla_cli.errors import WbvlaError
    from wbvla_cli.evaluation.protocols import ComsConfig

    cfg = ComsConfig()
    try:
        rc = robot_constants(a.robot)
    except WbvlaError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    impulse = cfg.push_force_n * cfg.push_duration_s
    out = {
        "robot": a.robot,
        "constants": {k: round(v, 4) for k, v in rc.items()},
        "protocol": {
            "push_force_n": cfg.push_force_n,
            "push_duration_s": cfg.push_duration_s,
            "push_interval_s": cfg.push_interval_s,
            "duration_s": cfg.duration_s,
        },  # fmt: skip
        "max_kick_m_s": round(impulse / rc["mass_kg"], 3),
        "max_capture_point_shift_m": round(impulse / rc["mass_kg"] * np.sqrt(rc["com_height_m"] / G), 3),
        "strategies": {
            "ankle (the trials that never need a step)": simulate(rc, cfg, a.trials, a.seed, step=False),
            "step, swing 0.3 s, walk back at 0.3 m/s": simulate(rc, cfg, a.trials, a.seed, step=True),
            "step, swing 0.2 s, walk back at 0.3 m/s": simulate(
                rc, cfg, a.trials, a.seed, step=True, swing_s=0.2
            ),
            "step, swing 0.3 s, walk back at 0.15 m/s": simulate(
                rc, cfg, a.trials, a.seed, step=True, return_speed=0.15
            ),  # fmt: skip
            "step, swing 0.3 s, no walk back": simulate(
                rc, cfg, a.trials, a.seed, step=True, return_speed=0.0
            ),
        },
        "step, swing 0.3 s, walk back at 0.3 m/s, by mass": {
            f"{s:g}x": simulate(rc, cfg, a.trials, a.seed, step=True, mass_scale=s)["sway_mean"]
            for s in (2, 3, 4)
        },
    }
    if a.out:
        from wbvla_cli.fsutil import write_json

        write_json(a.out, out)  # a temporary name, renamed at the end
    print(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
