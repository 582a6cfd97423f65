"""Domain-randomisation hooks over the batched simulator.

Each term writes per-environment values through ``mujoco.batch`` model expansion (masses, COM offsets,
friction, restitution, PD gains) or the simulator's own hooks (actuation offset, action delay). Ranges
are relative to the nominal model, sampled per env on reset with a numpy Generator.

Restitution: MuJoCo contacts are soft; bounce is governed by the contact damping ratio
(``geom_solref[:, 1]``). We map restitution e in [0, 1] to a damping ratio of max(1 - e, 0.05) (1: critically
damped, no bounce; smaller: bouncier), an approximation documented in docs/simulation.md.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from wbvla_cli.config import require
from wbvla_cli.sim.batched import BatchedSim


@dataclass(frozen=True)
class DomainRandomization:
    link_mass_scale: tuple[float, float] = (1.0, 1.0)
    torso_payload_kg: tuple[float, float] = (0.0, 0.0)
    hand_payload_kg: tuple[float, float] = (0.0, 0.0)  # added to the last link of each arm
    com_offset_m: float = 0.0  # uniform in [-c, c] per axis, torso COM
    friction: tuple[float, float] = (1.0, 1.0)  # absolute sliding friction of the robot's geoms
    restitution: tuple[float, float] = (0.0, 0.0)
    kp_scale: tuple[float, float] = (1.0, 1.0)
    kd_scale: tuple[float, float] = (1.0, 1.0)
    actuation_offset_rad: float = 0.0  # uniform in [-a, a] per joint
    action_delay_steps: tuple[int, int] = (0, 0)

    def validate(self) -> None:
        for name in (
            "link_mass_scale",
            "friction",
            "kp_scale",
            "kd_scale",
            "restitution",
            "torso_payload_kg",
            "hand_payload_kg",
        ):
            lo, hi = getattr(self, name)
            require(lo <= hi, f"{name}: low {lo} is above high {hi}")
        require(self.link_mass_scale[0] > 0 and self.kp_scale[0] > 0, "mass and kp scales must be positive")
        require(0.0 <= self.restitution[0] and self.restitution[1] <= 1.0, "restitution must lie in [0, 1]")
        require(self.action_delay_steps[0] >= 0, "action delay must be >= 0")


class Randomizer:
    """Samples and applies a :class:`DomainRandomization` to chosen envs of a :class:`BatchedSim`."""

    def __init__(self, sim: BatchedSim, cfg: DomainRandomization, rng: np.random.Generator):
        cfg.validate()
        self.sim, self.cfg, self.rng = sim, cfg, rng
        m = sim.model
        robot_bodies = np.array([b for b in range(m.nbody) if m.body_rootid[b] == sim.scene.pelvis_id])
        self.robot_bodies = robot_bodies
        self.robot_geoms = np.array(
            [g for g in range(m.ngeom) if m.geom_bodyid[g] in set(robot_bodies.tolist())]
        )
        self.nominal = {
            "body_mass": m.body_mass.copy(),
            "body_inertia": m.body_inertia.copy(),
            "body_ipos": m.body_ipos.copy(),
            "actuator_gainprm": m.actuator_gainprm.copy(),
            "actuator_biasprm": m.actuator_biasprm.copy(),
        }
        robot = sim.scene.robot
        arms = robot.arms
        half = len(arms) // 2
        self.hand_bodies = (
            np.array([m.jnt_bodyid[m.joint(arms[half - 1]).id], m.jnt_bodyid[m.joint(arms[-1]).id]])
            if half
            else np.zeros(0, dtype=np.int64)
        )
        self.params: dict[str, np.ndarray] = {}
        if sim.action_delay.max_delay < cfg.action_delay_steps[1]:
            raise ValueError("the simulator's max_action_delay is below the configured action delay range")

    def _u(self, lo_hi, shape) -> np.ndarray:
        lo, hi = lo_hi
        return self.rng.uniform(lo, hi, size=shape)

    def apply(self, env_ids: np.ndarray | None = None) -> dict[str, np.ndarray]:
        sim, cfg = self.sim, self.cfg
        ids = sim.all_ids if env_ids is None else np.asarray(env_ids)
        n = len(ids)
        nb = len(self.robot_bodies)
        out: dict[str, np.ndarray] = {}
        mass = sim.expand("body_mass")
        inertia = sim.expand("body_inertia")
        ipos = sim.expand("body_ipos")
        scale = self._u(cfg.link_mass_scale, (n, nb))
        mass[np.ix_(ids, self.robot_bodies)] = self.nominal["body_mass"][self.robot_bodies] * scale
        inertia[np.ix_(ids, self.robot_bodies)] = (
            self.nominal["body_inertia"][self.robot_bodies] * scale[..., None]
        )
        torso = sim.scene.torso_id
        payload = self._u(cfg.torso_payload_kg, n)
        mass[ids, torso] = np.maximum(mass[ids, torso] + payload, 0.1 * self.nominal["body_mass"][torso])
        if len(self.hand_bodies):
            hp = self._u(cfg.hand_payload_kg, (n, len(self.hand_bodies)))
            cur = mass[np.ix_(ids, self.hand_bodies)]
            mass[np.ix_(ids, self.hand_bodies)] = np.maximum(
                cur + hp, 0.1 * self.nominal["body_mass"][self.hand_bodies]
            )
            out["hand_payload"] = hp
        offs = (
            self.rng.uniform(-cfg.com_offset_m, cfg.com_offset_m, size=(n, 3))
            if cfg.com_offset_m > 0
            else np.zeros((n, 3))
        )
        ipos[ids, torso] = self.nominal["body_ipos"][torso] + offs
        out.update(mass_scale=scale, torso_payload=payload, com_offset=offs)

        fr = sim.expand("geom_friction")
        mu = self._u(cfg.friction, (n, 1))
        fr[np.ix_(ids, self.robot_geoms, np.array([0]))] = mu[:, None, :]
        solref = sim.expand("geom_solref")
        e = self._u(cfg.restitution, (n, 1))
        solref[np.ix_(ids, self.robot_geoms, np.array([1]))] = np.maximum(1.0 - e, 0.05)[:, None, :]
        out.update(friction=mu[:, 0], restitution=e[:, 0])

        gain = sim.expand("actuator_gainprm")
        bias = sim.expand("actuator_biasprm")
        kps = self._u(cfg.kp_scale, (n, sim.nj))
        kds = self._u(cfg.kd_scale, (n, sim.nj))
        gain[ids, :, 0] = self.nominal["actuator_gainprm"][:, 0] * kps
        bias[ids, :, 1] = self.nominal["actuator_biasprm"][:, 1] * kps
        bias[ids, :, 2] = self.nominal["actuator_biasprm"][:, 2] * kds
        out.update(kp_scale=kps, kd_scale=kds)

        a = cfg.actuation_offset_rad
        sim.actuation_offset[ids] = self.rng.uniform(-a, a, size=(n, sim.nj)) if a > 0 else 0.0
        lo, hi = cfg.action_delay_steps
        delays = self.rng.integers(lo, hi + 1, size=n)
        sim.action_delay.set_delays(delays, ids)
        out.update(actuation_offset=sim.actuation_offset[ids].copy(), action_delay=delays)
        sim.set_const(ids)  # masses feed derived constants (subtree masses, armature-weighted inertias)
        for k, v in out.items():
            self.params.setdefault(k, np.zeros((sim.num_envs,) + np.shape(v)[1:]))[ids] = v
        return out
