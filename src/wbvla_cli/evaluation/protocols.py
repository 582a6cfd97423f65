"""The two simulation protocols of the paper's Table 4 (App. B.4), with trials run in parallel.

Accuracy: per primitive (forward/backward |v_x| = 0.3 m/s, lateral |v_y| = 0.3 m/s, turning |w_z| = 0.3 rad/s),
``trials`` envs alternating the two directions, each: ``warmup_s`` standing, a 5 s active phase with a constant
command, a 10 s settling phase with zero command; errors over the settling phase against the reference pose
integrated from the commanded velocity during the active phase.

CoM sway: standing and squatting (stance height lowered); 14-DoF arm clips replayed at 2.0x speed and 1.5x
amplitude about the default pose with N(0, 0.02^2) noise; horizontal pushes up to 150 N and yaw torques up to
30 N m on the torso, 0.2 s each, about every 2.5 s (+-0.5 s jitter); sway over ``duration_s`` after the warm-up.

A fall (base tilt beyond 60 degrees or pelvis below half its standing height) or a NaN action fails a trial; a
failed trial is counted in ``falls`` (with its reason) and left out of the error statistics.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from wbvla_cli.contracts import CRUISE_SPEED, MAX_SQUAT_DROP
from wbvla_cli.evaluation import metrics as M
from wbvla_cli.lmo.arm_motion import ClipLibrary, ClipPlayer
from wbvla_cli.sim.batched import BatchedSim
from wbvla_cli.sim.warp_backend import make_sim

PRIMITIVES = ("forward_backward", "left_right", "turning")
POSTURES = ("standing", "squatting")


@dataclass(frozen=True)
class AccuracyConfig:
    speed: float = CRUISE_SPEED[0]  # m/s or rad/s (the cruise speeds are equal)
    active_s: float = 5.0
    settle_s: float = 10.0
    warmup_s: float = 1.0


@dataclass(frozen=True)
class ComsConfig:
    duration_s: float = 20.0
    warmup_s: float = 2.0
    squat_drop_m: float = MAX_SQUAT_DROP
    arm_speed: float = 2.0
    arm_amplitude: float = 1.5
    arm_noise: float = 0.02
    push_force_n: float = 150.0
    push_torque_nm: float = 30.0
    push_duration_s: float = 0.2
    push_interval_s: float = 2.5
    push_jitter_s: float = 0.5


class PushSchedule:
    """Torso wrench events for n envs: force (n, 3) and yaw torque (n, 3) held for ``duration`` seconds."""

    def __init__(self, n: int, cfg: ComsConfig, rng: np.random.Generator, start_s: float):
        self.cfg, self.rng, self.n = cfg, rng, n
        self.next_t = start_s + rng.uniform(0.0, cfg.push_interval_s, size=n)
        self.end_t = np.full(n, -1.0)
        self.force = np.zeros((n, 3))
        self.torque = np.zeros((n, 3))
        self.events: list[list[tuple[float, float, float]]] = [[] for _ in range(n)]  # (time, |F|, tau_z)

    def wrench(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """The wrench to apply during the control period starting at time ``t``."""
        c = self.cfg
        start = t >= self.next_t
        for i in np.flatnonzero(start):
            ang = self.rng.uniform(0, 2 * np.pi)
            mag = self.rng.uniform(0, c.push_force_n)
            tz = self.rng.uniform(-c.push_torque_nm, c.push_torque_nm)
            self.force[i] = [mag * np.cos(ang), mag * np.sin(ang), 0.0]
            self.torque[i] = [0.0, 0.0, tz]
            self.end_t[i] = t + c.push_duration_s
            self.next_t[i] = t + c.push_interval_s + self.rng.uniform(-c.push_jitter_s, c.push_jitter_s)
            self.events[i].append((float(t), float(mag), float(tz)))
        on = t < self.end_t - 1e-9
        return np.where(on[:, None], self.force, 0.0), np.where(on[:, None], self.torque, 0.0)


def _fallen(sim: BatchedSim, h_nom: float) -> np.ndarray:
    up = sim.base_rot[:, 2, 2]
    return (up < 0.5) | (sim.base_pos[:, 2] < 0.5 * h_nom)


class Failures:
    """Which trials failed, at which control step and why (the first reason wins)."""

    def __init__(self, n: int, total_steps: int):
        self.failed = np.zeros(n, dtype=bool)
        self.step = np.full(n, total_steps)
        self.reason = [""] * n

    def mark(self, mask: np.ndarray, k: int, why: str) -> None:
        new = np.asarray(mask) & ~self.failed
        for i in np.flatnonzero(new):
            self.reason[i] = why
        self.step[new] = k
        self.failed |= new

    def of(self, idx: np.ndarray) -> list[str]:
        return [self.reason[i] for i in idx if self.failed[i]]


def _start(sim: BatchedSim, rng: np.random.Generator, yaw: np.ndarray) -> None:
    n = sim.num_envs
    q = np.tile(sim.standing_qpos(), (n, 1))
    b = sim.scene.base_qpos_adr
    q[:, b + 3 : b + 7] = np.stack([np.cos(yaw / 2), np.zeros(n), np.zeros(n), np.sin(yaw / 2)], axis=1)
    sim.reset(qpos=q)


def run_accuracy(
    scene,
    controller,
    trials: int,
    cfg: AccuracyConfig,
    seed: int,
    threads: int,
    progress=None,
    backend: str = "mujoco",
) -> dict[str, Any]:
    """Returns per-primitive cells and the traces for plotting."""
    rng = np.random.default_rng(seed)
    n = len(PRIMITIVES) * trials
    sim = make_sim(backend, scene, n, threads=threads)
    dt = sim.control_dt
    prim = np.repeat(np.arange(len(PRIMITIVES)), trials)
    sign = np.tile(np.where(np.arange(trials) % 2 == 0, 1.0, -1.0), len(PRIMITIVES))
    cmd = np.zeros((n, 3))
    cmd[np.arange(n), prim] = sign * cfg.speed
    yaw0 = rng.uniform(-np.pi, np.pi, n)
    _start(sim, rng, yaw0)
    controller.reset()
    h_nom = float(sim.standing_qpos()[scene.base_qpos_adr + 2])
    n_warm, n_act, n_set = (int(round(x / dt)) for x in (cfg.warmup_s, cfg.active_s, cfg.settle_s))
    total = n_warm + n_act + n_set
    targets = np.tile(sim.default_targets, (n, 1))
    fails = Failures(n, total)
    pos = np.zeros((total, n, 2))
    yaw = np.zeros((total, n))
    p_start = np.zeros((n, 2))
    y_start = np.zeros(n)
    for k in range(total):
        if k == n_warm:
            p_start, y_start = sim.base_pos[:, :2].copy(), sim.base_yaw.copy()
        active = n_warm <= k < n_warm + n_act
        command = np.zeros((n, 4))
        command[:, 3] = h_nom
        if active:
            command[:, :3] = cmd
        targets, ok = controller.act(sim, command, targets)
        fails.mark(~ok, k, f"non-finite action at t={k * dt:.2f} s")
        targets[~np.isfinite(targets)] = 0.0
        sim.step(targets)
        fails.mark(_fallen(sim, h_nom) | sim.failed, k, f"fell at t={(k + 1) * dt:.2f} s")
        pos[k], yaw[k] = sim.base_pos[:, :2], sim.base_yaw
        if progress:
            progress(1)
    p_ref, y_ref = M.integrate_reference(p_start, y_start, cmd, dt, n_act)
    sl = slice(n_warm + n_act, total)
    pe, ye = M.settling_errors(pos[sl], yaw[sl], p_ref, y_ref)
    moved = M.commanded_progress(
        pos[n_warm + n_act - 1], yaw[n_warm + n_act - 1], p_start, y_start, cmd, cfg.active_s
    )
    cells = {}
    for j, name in enumerate(PRIMITIVES):
        idx = np.flatnonzero(prim == j)
        good = idx[~fails.failed[idx]]
        pm, ps = M.mean_std(pe[good])
        ym, ys = M.mean_std(ye[good])
        mm, _ = M.mean_std(moved[good])
        cells[name] = {
            "pos_err_mean": pm, "pos_err_std": ps, "yaw_err_mean": ym, "yaw_err_std": ys,
            "falls": int(fails.failed[idx].sum()), "trials": int(len(idx)),
            "moved_ratio": mm, "failures": fails.of(idx),
        }  # fmt: skip
    traces = {"t": np.arange(total) * dt, "pos": pos, "yaw": yaw, "prim": prim, "sign": sign, "p_start": p_start,
              "y_start": y_start, "p_ref": p_ref, "y_ref": y_ref, "n_warm": n_warm, "n_act": n_act, "failed": fails.failed,
              "fail_step": fails.step}  # fmt: skip
    return {"cells": cells, "traces": traces}


def run_coms(
    scene,
    controller,
    trials: int,
    cfg: ComsConfig,
    clips: ClipLibrary,
    seed: int,
    threads: int,
    progress=None,
    backend: str = "mujoco",
) -> dict[str, Any]:
    rng = np.random.default_rng(seed)
    n = len(POSTURES) * trials
    sim = make_sim(backend, scene, n, threads=threads)
    dt = sim.control_dt
    robot = scene.robot
    posture = np.repeat(np.arange(len(POSTURES)), trials)
    _start(sim, rng, rng.uniform(-np.pi, np.pi, n))
    controller.reset()
    h_nom = float(sim.standing_qpos()[scene.base_qpos_adr + 2])
    h_star = np.where(posture == 1, h_nom - cfg.squat_drop_m, h_nom)
    arms = robot.group_slice("arms")
    default = robot.default_vector()
    m = scene.model
    lim = np.array([m.jnt_range[m.joint(j).id] for j in robot.arms]) if robot.arms else np.zeros((0, 2))
    player = (
        ClipPlayer(
            clips,
            n,
            dt,
            rng,
            default[arms],
            segment_s=(1e9, 1e9),
            rate=(1.0, 1.0),
            rate_jitter=0.0,
            noise_std=cfg.arm_noise,
            speed=cfg.arm_speed,
            amplitude=cfg.arm_amplitude,
        )  # fmt: skip
        if robot.arms
        else None
    )
    pushes = PushSchedule(n, cfg, rng, start_s=cfg.warmup_s)
    n_warm, n_meas = int(round(cfg.warmup_s / dt)), int(round(cfg.duration_s / dt))
    total = n_warm + n_meas
    targets = np.tile(sim.default_targets, (n, 1))
    fails = Failures(n, total)
    com = np.zeros((total, n, 2))
    height = np.zeros((total, n))  # pelvis height: does the controller stand (or squat) at h*?
    for k in range(total):
        t = k * dt
        command = np.zeros((n, 4))
        command[:, 3] = h_star
        targets, ok = controller.act(sim, command, targets)
        if player is not None and k >= n_warm:  # arms hold their default pose while the posture settles
            targets[:, arms] = np.clip(player.step(), lim[:, 0], lim[:, 1])
        fails.mark(~ok, k, f"non-finite action at t={t:.2f} s")
        targets[~np.isfinite(targets)] = 0.0
        if k >= n_warm:
            f, tau = pushes.wrench(t)
            sim.set_torso_wrench(f, tau)
        sim.step(targets)
        fails.mark(_fallen(sim, h_nom) | sim.failed, k, f"fell at t={t + dt:.2f} s")
        com[k] = sim.com[:, :2]
        height[k] = sim.base_pos[:, 2]
        if progress:
            progress(1)
    sway = M.com_sway(com[n_warm:])
    cells = {}
    for j, name in enumerate(POSTURES):
        idx = np.flatnonzero(posture == j)
        good = idx[~fails.failed[idx]]
        cm, cs = M.mean_std(sway[good])
        # mean pelvis height error over the measured window (the trials that stayed up): a wbvla addition
        he = np.abs(height[n_warm:, good] - h_star[good]).mean(axis=0) if good.size else np.zeros(0)
        hm, hs = M.mean_std(he)
        cells[name] = {"coms_mean": cm, "coms_std": cs, "height_err_mean": hm, "height_err_std": hs,
                       "falls": int(fails.failed[idx].sum()), "trials": int(len(idx)),
                       "failures": fails.of(idx)}  # fmt: skip
    traces = {"t": np.arange(total) * dt, "com": com, "posture": posture, "n_warm": n_warm,
              "pushes": pushes.events, "failed": fails.failed, "fail_step": fails.step}  # fmt: skip
    return {"cells": cells, "traces": traces}
