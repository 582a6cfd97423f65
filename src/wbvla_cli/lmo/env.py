"""The LMO training environment: rsl-rl-lib 5.x ``VecEnv`` over the batched MuJoCo simulator.

Per control step (50 Hz at the default timestep and decimation): the policy's leg actions become PD targets
``q_default + action_scale * a``; the arms follow the disturbance generator (random pose targets in Stage I,
time-warped clips in Stage II), the waist and grippers hold their default pose; targets reach the actuators
after a per-env action lag of 2-8 physics substeps; torque noise is injected on the legs. The waist is not the
policy's: on the X2 layout it is a single yaw joint the upper-body controller owns.

Observations (TensorDict): ``policy`` stacks ``history`` frames (newest first) of
``[u_t (4), w * ang_vel_scale (3), g (3), q - q_default (Jo), qd * joint_vel_scale (Jo), a_{t-1} (L)]`` with
lagged IMU (w, g) and joint readings; Jo = legs + waist + arms. ``privileged`` (critic only) adds base linear
velocity, pelvis height, foot contacts, the shaped references, unlagged IMU and the randomisation parameters.

Episodes end on a fall (tilt beyond 60 degrees or the pelvis below half its standing height), a MuJoCo
failure or NaN (counted in ``extras["log"]["Metrics/nan_resets"]``), or the time limit (``time_outs``).
"""

from __future__ import annotations

import math
import time
from typing import Any

import mujoco
import numpy as np
import torch
from rsl_rl.env import VecEnv
from tensordict import TensorDict

from wbvla_cli.arrays import Arrays
from wbvla_cli.errors import ConfigError
from wbvla_cli.lmo import rewards as R
from wbvla_cli.lmo.arm_motion import (
    ClipLibrary,
    ClipPlayer,
    RandomArmTargets,
    generate_library,
    read_clip_file,
)
from wbvla_cli.lmo.commands import CommandSampler, ReferenceShaper, SegmentTracker
from wbvla_cli.lmo.config import LmoEnvConfig
from wbvla_cli.lmo.runtime import (
    STATION_LEASH,
    STATION_SCALE,
    GaitReference,
    RecoveryLatch,
    advance_anchor,
    moving,
)
from wbvla_cli.lmo.symmetry import Mirror, joint_mirror
from wbvla_cli.robots import registry
from wbvla_cli.robots.posture import squat_pose
from wbvla_cli.robots.spec import RobotSpec
from wbvla_cli.sim.batched import quat_to_mat
from wbvla_cli.sim.delay import FractionalDelay
from wbvla_cli.sim.randomization import DomainRandomization, Randomizer
from wbvla_cli.sim.scene import SceneSpec, build_scene
from wbvla_cli.sim.warp_backend import make_sim


def default_clip_library(robot: RobotSpec, model: mujoco.MjModel, seed: int = 0) -> ClipLibrary:
    """The built-in arm-motion library for ``robot``'s arm joints (default pose and joint limits)."""
    arms = robot.group_slice("arms")
    default = robot.default_vector()[arms]
    rng = np.array([model.jnt_range[model.joint(j).id] for j in robot.arms])
    return generate_library(default, rng[:, 0], rng[:, 1], seed=seed)


ANCHOR_LEASH_M, ANCHOR_LEASH_RAD = STATION_LEASH  # the anchor stays within this of the base (lmo/runtime.py)


class _Constants:
    """The environment's constant vectors and index arrays on its arrays (numpy, or tensors on the device)."""

    def __init__(self, env: LmoEnv, A: Arrays):
        sc, legs = env.scene, env.legs
        f, i = A.asarray, A.index
        self.default = f(env.default)
        self.default_leg = f(env.default_leg)
        self.default_obs = f(env.default[env.obs_joints])
        self.kp_leg, self.tl_leg = f(env.kp_leg), f(env.tl_leg)
        self.q_lower_leg, self.q_upper_leg = f(env.q_lower[legs]), f(env.q_upper[legs])
        self.qd_limit = f(np.full(env.num_actions, env.cfg.qd_limit))
        self.knee_default = f(env.default_leg[env.knee_idx])
        self.knee_travel = f(env.knee_squat - env.default_leg[env.knee_idx])
        self.knee_idx, self.hip_idx = i(env.knee_idx), i(env.hip_idx)
        self.ankle_idx, self.roll_idx = i(env.ankle_idx), i(env.roll_idx)
        self.knee_body, self.foot_ids = i(env.knee_body), i(np.asarray(sc.foot_ids))
        self.qpos_adr, self.dof_adr = i(np.asarray(sc.qpos_adr)), i(np.asarray(sc.dof_adr))
        self.leg_qpos_adr = i(np.asarray(sc.qpos_adr)[legs])
        self.obs_joints = i(env.obs_joints)
        self.foot_corners = f(env.foot_corners)
        self.stand = f(env.sim.standing_qpos())
        self.station_scale = f(np.asarray(STATION_SCALE, dtype=np.float64))


class LmoEnv(VecEnv):
    """N envs of the LMO task. Shapes: N = num_envs, L = leg joints = num_actions."""

    def __init__(self, cfg: LmoEnvConfig, clip_library: ClipLibrary | None = None):
        self.cfg = cfg
        self.device = "cpu"
        self.robot = registry.get(cfg.robot)
        dr0 = cfg.dr
        lag_max = (
            max(dr0.action_lag_steps[1], dr0.joint_lag_steps[1], dr0.imu_lag_steps[1]) if dr0.enabled else 0
        )
        self.scene = build_scene(
            self.robot, SceneSpec(action_history=dr0.action_lag_steps[1] + 2 if dr0.enabled else 0)
        )
        self.sim = make_sim(cfg.backend, self.scene, cfg.num_envs, threads=cfg.threads, device=cfg.sim_device,
                            decimation=cfg.decimation)  # fmt: skip
        sim, robot, m = self.sim, self.robot, self.scene.model
        self.num_envs = cfg.num_envs
        self.dt = sim.control_dt
        self.max_episode_length = int(round(cfg.episode_s / self.dt))
        # host draws (the randomisation hooks write the model on the host); the environment's own draws come
        # from A: this same Generator on numpy, a torch Generator on the simulator's device on torch
        self.rng = np.random.default_rng(cfg.seed)
        on_torch = cfg.arrays == "torch" or (cfg.arrays == "auto" and sim.backend == "warp")
        if on_torch:
            dev = sim.tensor("qpos").device
            self.A = Arrays.torch(
                str(dev), seed=cfg.seed, dtype=torch.float32 if dev.type == "cuda" else None
            )
            self.device = str(dev)
        else:
            self.A = Arrays.numpy(self.rng)
        A = self.A
        self._ep = torch.zeros(self.num_envs, dtype=torch.long, device=self.device)

        # ---- joint groups
        self.legs = robot.group_slice("legs")
        self.arms = robot.group_slice("arms")
        n_obs_j = robot.group_slice("arms").stop  # legs + waist + arms
        self.obs_joints = np.arange(n_obs_j)
        self.num_actions = self.legs.stop - self.legs.start
        self.default = robot.default_vector()
        self.default_leg = self.default[self.legs]
        kp, kd, tl = robot.gain_vectors()
        self.kp_leg, self.tl_leg = kp[self.legs], tl[self.legs]
        jr = np.array([m.jnt_range[m.joint(j).id] for j in robot.actuated_joints])
        self.q_lower, self.q_upper = jr[:, 0], jr[:, 1]
        leg_names = robot.legs
        self.knee_idx = np.array([i for i, j in enumerate(leg_names) if "knee" in j])
        self.hip_idx = np.array([i for i, j in enumerate(leg_names) if "hip_roll" in j or "hip_yaw" in j])
        self.ankle_idx = np.array([i for i, j in enumerate(leg_names) if "ankle_roll" in j])
        self.roll_idx = np.array([i for i, j in enumerate(leg_names) if "roll" in j])
        if len(self.knee_idx) != 2:
            raise ConfigError(
                f"robot '{robot.name}': the LMO environment needs exactly two leg joints named '*knee*'"
            )
        self.knee_body = np.array([m.jnt_bodyid[m.joint(leg_names[i]).id] for i in self.knee_idx])

        # ---- nominal heights and the squat knee reference
        stand = sim.standing_qpos()
        b = self.scene.base_qpos_adr
        self.h_nom = float(stand[b + 2])
        self.max_drop = float(cfg.commands.squat_drop_m[1])
        if self.max_drop > 0:
            sq = squat_pose(self.scene, self.max_drop)
            self.knee_squat = sq[self.legs][self.knee_idx]
        else:
            self.knee_squat = self.default_leg[self.knee_idx]
        self.foot_corners = self._sole_corners()

        # ---- commands, shaping, segments
        self.commands = CommandSampler(self.num_envs, cfg.commands, self.dt, self.h_nom, A)
        self.shaper = ReferenceShaper(self.num_envs, cfg.shaping, self.dt, A)
        self.segments = SegmentTracker(self.num_envs, arrays=A)
        self.weights = {k: v for k, v in cfg.weights().items() if v != 0.0}

        # ---- arms
        arm_default = self.default[self.arms]
        self.arm_gen: ClipPlayer | RandomArmTargets | None = None
        if not robot.arms:  # a robot without arms: nothing to disturb the legs with
            pass
        elif cfg.arms.mode == "clips":
            lib = clip_library
            if lib is None:
                lib = (
                    read_clip_file(cfg.arms.clip_file, width=len(robot.arms))
                    if cfg.arms.clip_file
                    else default_clip_library(robot, m, cfg.seed)
                )
            if lib.width != len(robot.arms):
                raise ConfigError(
                    f"arm-motion clips have {lib.width} joints, robot '{robot.name}' has {len(robot.arms)} arm joints"
                )
            self.clip_library = lib
            a = cfg.arms
            self.arm_gen = ClipPlayer(lib, self.num_envs, self.dt, A, arm_default, segment_s=a.segment_s,
                                           rate=a.rate, rate_jitter=a.rate_jitter, noise_std=a.noise_std,
                                      amplitude=(a.amplitude[0], a.amplitude[1]))  # fmt: skip
        elif cfg.arms.mode == "random":
            gen = RandomArmTargets(self.num_envs, self.dt, A, arm_default, self.q_lower[self.arms],
                                   self.q_upper[self.arms], cfg.arms.interval_s)  # fmt: skip
            gen.factor = cfg.arms.curriculum_start
            self.arm_gen = gen
        self.curriculum = {"falls": 0, "env_steps": 0}

        # ---- randomisation
        dr = cfg.dr
        self.dr_full = dr  # the table's ranges; dr_cfg is them at the current curriculum level
        self.dr_level = dr.curriculum_start if dr.enabled else 0.0
        self.dr_cfg = dr.at_level(self.dr_level)
        self.randomizer = Randomizer(sim, self._sim_randomization(self.dr_cfg), self.rng)
        self.max_lag = lag_max
        self.action_lag = A.zeros_int(self.num_envs)
        self.imu_delay = FractionalDelay(self.num_envs, 6, self.max_lag, cfg.decimation, A)
        self.joint_delay = FractionalDelay(self.num_envs, 2 * n_obs_j, self.max_lag, cfg.decimation, A)
        self.push_steps = max(1, int(round(dr.push_interval_s / self.dt)))
        self.push_phase = A.zeros_int(self.num_envs)
        # torso wrench pushes (the CoM-sway protocol's kind): force and yaw torque held for push_duration_s
        self.push_level = dr.push_curriculum_start if dr.enabled else 0.0
        self.push_len = max(1, int(round(dr.push_duration_s / self.dt)))
        self.push_left = A.zeros_int(self.num_envs)
        self.push_wrench = A.zeros((self.num_envs, 6))
        # the randomisation parameters the critic observes, on the environment's arrays (copied at resets)
        self.priv_params = A.zeros((self.num_envs, 3))
        self.priv_params[:, 0] = 1.0
        self.priv_params[:, 2] = 1.0

        # ---- constants on the environment's arrays (the numpy attributes above stay numpy)
        self.k = _Constants(self, A)

        # ---- buffers
        L = self.num_actions
        self.actions = A.zeros((self.num_envs, L))
        self.actions_prev = A.zeros((self.num_envs, L))
        self.actions_prev2 = A.zeros((self.num_envs, L))
        self.qd_prev = A.zeros((self.num_envs, L))
        self.foot_pos_prev = A.zeros((self.num_envs, 2, 3))
        self.contact_prev = A.ones_bool((self.num_envs, 2))
        self.air_time = A.zeros((self.num_envs, 2))
        self.v_ref = A.zeros((self.num_envs, 3))
        self.h_ref = A.full(self.num_envs, self.h_nom)
        # the anchor: where the shaped reference, integrated from the last reset, puts the base (world xy and
        # heading), kept within a leash of the base; read by the stop-and-settle terms when they are weighted
        self.anchor_on = bool({"track_position", "track_heading"} & set(self.weights)) or cfg.observe_anchor
        self.anchor_xy = A.zeros((self.num_envs, 2))
        self.anchor_yaw = A.zeros(self.num_envs)
        # observe_anchor: (anchor - base) in the heading frame and the heading offset, scaled (N, 3)
        self.anchor_offset = A.zeros((self.num_envs, 3))
        self.extra_dim = 3 if cfg.observe_anchor else 0
        self.gait_on = cfg.gait_period_s > 0
        self.phase = A.uniform(0.0, 1.0, self.num_envs)  # gait clock, strides
        self.stance_ref = A.ones_bool((self.num_envs, 2))
        self.recovery = RecoveryLatch(self.num_envs, cfg.recovery_tilt, cfg.recovery_rate,
                                      int(round(cfg.recovery_hold_s / self.dt)), A,
                                      capture=cfg.recovery_capture,
                                      baseline_steps=int(round(cfg.recovery_baseline_s / self.dt)),
                                      posture=cfg.recovery_baseline_posture, nominal_height=self.h_nom,
                                      release=cfg.recovery_release_tilt)  # fmt: skip
        self.stepping = A.zeros_bool(self.num_envs)  # a flag is on, or recovering: the clock runs
        self.frame_dim = 4 + (2 if self.gait_on else 0) + 6 + 2 * n_obs_j + L
        self.gait_ref = (
            GaitReference.for_robot(robot, cfg.gait_reference_rad, cfg.gait_stance, cfg.gait_sweep_rad)
            if cfg.gait_reference_rad > 0
            else None
        )
        self.sweep_speed = np.asarray(
            cfg.commands.cruise, dtype=np.float64
        )  # unit sweep direction (velocity)
        self.obs_hist = A.zeros((self.num_envs, cfg.history, self.frame_dim), dtype=A.xp.float32)
        self.ep_sums: dict[str, Any] = {k: A.zeros(self.num_envs) for k in self.weights}
        self.nan_resets = 0
        self.total_falls = 0
        self.physics_s = 0.0  # wall time inside the simulator's step (for the overhead benchmark)
        self.mirror = self._build_mirror(m)

        self._reset_envs(A.arange(self.num_envs))
        self._obs = self._observe(A.arange(self.num_envs), fresh=True)

    # ------------------------------------------------------------------ VecEnv
    @property
    def episode_length_buf(self) -> torch.Tensor:
        return self._ep

    @episode_length_buf.setter
    def episode_length_buf(self, value: torch.Tensor) -> None:
        self._ep = value.to(dtype=torch.long, device=self.device).clone()

    def get_observations(self) -> TensorDict:
        return self._obs

    def step(self, actions: torch.Tensor) -> tuple[TensorDict, torch.Tensor, torch.Tensor, dict]:
        """actions (N, L) -> (obs, rewards (N,), dones (N,), extras)."""
        cfg, sim, A, k = self.cfg, self.sim, self.A, self.k
        xp = A.xp
        a: Any = (
            actions.detach().cpu().numpy().astype(np.float64)
            if A.is_numpy
            else actions.detach().to(device=A.device, dtype=A.float)
        )
        bad_action = ~xp.all(xp.isfinite(a), axis=1)
        a = xp.clip(xp.where(xp.isfinite(a), a, 0.0), min=-100.0, max=100.0)
        self.actions_prev2[:] = self.actions_prev
        self.actions_prev[:] = self.actions
        self.actions[:] = a
        targets = A.zeros((self.num_envs, sim.nj)) + k.default
        targets[:, self.legs] = k.default_leg + cfg.action_scale * a
        if self.gait_ref is not None:  # the stepping reference of the phase and flags the policy observed
            u = self.commands.observation
            direction = self.gait_ref.direction(u, cfg.commands.mode, self.sweep_speed)
            direction = self.recovery.steer(direction)
            targets[:, self.legs] += self.gait_ref(self.phase, self.stepping, direction)
        if self.arm_gen is not None:
            targets[:, self.arms] = self.arm_gen.step()
        if self.dr_cfg.enabled and self.dr_cfg.torque_injection > 0:
            tau = A.zeros((self.num_envs, sim.nj))
            tau[:, self.legs] = (
                A.uniform(-1, 1, (self.num_envs, self.num_actions)) * self.dr_cfg.torque_injection * k.tl_leg
            )
            sim.set_joint_torque(self._out(tau))
        # a state that diverged (or was written) non-finite: MuJoCo would silently reset it to qpos0 in the step
        qpos, qvel = self._field("qpos"), self._field("qvel")
        failed = self._failed()
        failed[:] = ~xp.all(xp.isfinite(qpos), axis=1) | ~xp.all(xp.isfinite(qvel), axis=1)
        t_phys = time.perf_counter()
        sim.step(self._out(targets))
        self.physics_s += time.perf_counter() - t_phys

        # ---- read the state
        qpos, qvel = self._field("qpos"), self._field("qvel")
        broken = (
            self._failed()
            | ~xp.all(xp.isfinite(qpos), axis=1)
            | ~xp.all(xp.isfinite(qvel), axis=1)
            | (xp.max(xp.abs(xp.where(xp.isfinite(qvel), qvel, 0.0)), axis=1) > 1e3)
            | bad_action
        )
        if xp.any(broken):  # sanitise before anything reads it; these envs are reset below
            sim.reset(self._out(A.flatnonzero(broken)))
            qpos, qvel = self._field("qpos"), self._field("qvel")  # a copy when the env's float differs
        st = self._state(qpos, qvel)

        # ---- commands and references
        self.commands.step()
        flags = self.commands.flags
        if cfg.commands.mode == "velocity":
            v_ref = flags * self.commands.v_goal
            rate = cfg.shaping.height_rate_mps * self.dt
            self.shaper.h_ref += xp.clip(self.commands.h_star - self.shaper.h_ref, min=-rate, max=rate)
            h_ref = A.copy(self.shaper.h_ref)
        else:
            v_ref, h_ref = self.shaper.step(flags, self.commands.v_goal, self.commands.h_star)
        self.v_ref, self.h_ref = v_ref, h_ref
        speed = xp.linalg.vector_norm(st["lin_vel"][:, :2], axis=1) + xp.abs(st["ang_vel"][:, 2])
        _, j_dir = self.segments.step(flags, st["yaw"], speed)
        pos_err, yaw_err = self._advance_anchor(st, v_ref) if self.anchor_on else (None, None)
        moving = xp.any(flags != 0, axis=1)
        if self.gait_on:
            self.phase = (self.phase + self.dt / cfg.gait_period_s) % 1.0
            # the clock runs while a flag is on or while the IMU says the robot was disturbed (recovery)
            moving = moving | self.recovery.update(st["gravity"], st["ang_vel"], self.commands.h_star)
            self.stepping = moving
            legs_phase = xp.stack([self.phase, (self.phase + 0.5) % 1.0], axis=1)
            self.stance_ref = xp.where(moving[:, None], legs_phase < cfg.gait_stance, True)

        # ---- feet
        contact = st["contact"]
        first = contact & ~self.contact_prev
        self.air_time += self.dt
        air_at_touchdown = self.air_time * first
        self.air_time[contact] = 0.0
        self.contact_prev = contact
        foot_vel = (st["foot_pos"] - self.foot_pos_prev) / self.dt
        self.foot_pos_prev = st["foot_pos"]

        knee_ref = k.knee_default + ((self.h_nom - h_ref) / max(self.max_drop, 1e-6))[:, None] * k.knee_travel
        rs = R.RewardState(
            dt=self.dt, lin_vel=st["lin_vel"], ang_vel=st["ang_vel"], gravity=st["gravity"], v_ref=v_ref,
            base_height=st["height"], h_ref=h_ref, moving=moving, q=st["q_leg"], qd=st["qd_leg"], qd_prev=self.qd_prev,
            q_default=k.default_leg, q_target=targets[:, self.legs], q_lower=k.q_lower_leg,
            q_upper=k.q_upper_leg, qd_limit=k.qd_limit, tau=st["tau_leg"],
            tau_limit=k.tl_leg, kp=k.kp_leg, knee_ref=knee_ref, knee_idx=k.knee_idx, hip_idx=k.hip_idx,
            ankle_idx=k.ankle_idx, roll_idx=k.roll_idx, action=self.actions, action_prev=self.actions_prev,
            action_prev2=self.actions_prev2, foot_contact=contact, first_contact=first, air_time=air_at_touchdown,
            foot_z=st["foot_z"], foot_vel=foot_vel, foot_force=st["foot_force"], foot_corner_z=st["corner_z"],
            foot_y=st["foot_y"], foot_toe_heel_y=st["toe_heel_y"], knee_y=st["knee_y"], j_dir=j_dir,
            stance_ref=self.stance_ref if self.gait_on else None, pos_err=pos_err, yaw_err=yaw_err, xp=xp,
        )  # fmt: skip
        reward, terms = R.compute(rs, cfg.reward_params, self.weights)
        self.qd_prev = st["qd_leg"]

        # ---- terminations
        fell = (st["up"] < cfg.terminate_tilt_cos) | (st["height"] < cfg.terminate_height_frac * self.h_nom)
        terminated = fell | broken
        reward = xp.where(broken | ~xp.isfinite(reward), 0.0, reward)
        for name, v in terms.items():
            self.ep_sums[name] += xp.where(broken, 0.0, v)
        self._ep += 1
        ep = self._ep.numpy() if A.is_numpy else self._ep
        time_out = (ep >= self.max_episode_length) & ~terminated
        done = terminated | time_out

        # ---- pushes
        if self.dr_cfg.enabled and self.dr_cfg.push_velocity_mps > 0:
            push = A.flatnonzero(((ep + self.push_phase) % self.push_steps == 0) & ~done)
            if len(push):
                ang = A.uniform(0, 2 * math.pi, len(push))
                mag = A.uniform(0, self.dr_cfg.push_velocity_mps, len(push))
                dv = xp.stack([mag * xp.cos(ang), mag * xp.sin(ang), xp.zeros_like(mag)], axis=1)
                sim.kick_base(self._out(dv), self._out(push))
        if self.dr_cfg.enabled and (self.dr_cfg.push_force_n > 0 or self.dr_cfg.push_torque_nm > 0):
            self._push_wrenches(ep, done)

        # ---- logging and resets
        log = self._log(st, flags, v_ref, done, time_out, fell & ~broken, broken)
        self._update_curriculum(fell & ~broken)
        ids = A.flatnonzero(done)
        if len(ids):
            self._reset_envs(ids)
        self._obs = self._observe(ids, fresh=False, st=st)
        if A.is_numpy:
            extras = {"time_outs": torch.from_numpy(time_out), "log": log}
            return self._obs, torch.from_numpy(reward.astype(np.float32)), torch.from_numpy(done), extras
        return self._obs, reward.to(torch.float32), done, {"time_outs": time_out, "log": log}

    # ------------------------------------------------------------------ the simulator, on the env's arrays
    def _field(self, name: str):
        """A state array of the simulator (qpos, qvel, xpos, xmat, sensordata, actuator_force) on the
        environment's arrays: the simulator's own memory (numpy on C, tensors on Warp), in the env's float."""
        if self.A.is_numpy:
            return self.sim.raw(name)
        t = self.sim.tensor(name)
        return t if t.dtype == self.A.float else t.to(self.A.float)

    def _failed(self):
        """The simulator's per-env failure flags, writable, on the environment's arrays."""
        return self.sim.failed if self.A.is_numpy else self.sim.failed_t

    def _out(self, x):
        """An array of the environment's going to the simulator: as is, or a numpy view of a CPU tensor
        when the environment runs on torch next to the C backend."""
        if isinstance(x, torch.Tensor) and self.sim.backend == "mujoco":
            return x.numpy()
        return x

    # ------------------------------------------------------------------ pieces
    def _advance_anchor(self, st: dict[str, Any], v_ref) -> tuple[Any, Any]:
        """Integrate the reference one step (planar velocity in the reference's own heading frame) and return
        (anchor - base) in the base's heading frame (N, 2) and the heading offset (N,), each within its leash
        (lmo/runtime.py advance_anchor, which the robot side's StationOffset runs on odometry)."""
        xp = self.A.xp
        self.anchor_xy, self.anchor_yaw, local, dyaw = advance_anchor(
            self.anchor_xy, self.anchor_yaw, v_ref, st["base_pos"][:, :2], st["yaw"], self.dt
        )
        if self.extra_dim:
            self.anchor_offset = xp.concat([local, dyaw[:, None]], axis=1) * self.k.station_scale
        return local, dyaw

    def _push_wrenches(self, ep, done) -> None:
        """Start a torso wrench where a push is due, hold it for push_duration_s, then clear it."""
        dr, A = self.dr_cfg, self.A
        xp = A.xp
        start = A.flatnonzero(((ep + self.push_phase) % self.push_steps == 0) & ~done)
        if len(start):
            n = len(start)
            ang = A.uniform(0, 2 * math.pi, n)
            mag = self.push_level * A.uniform(0, dr.push_force_n, n)
            w = A.zeros((n, 6))
            w[:, 0], w[:, 1] = mag * xp.cos(ang), mag * xp.sin(ang)
            w[:, 5] = self.push_level * A.uniform(-dr.push_torque_nm, dr.push_torque_nm, n)
            self.push_wrench[start] = w
            self.push_left[start] = self.push_len
        on = (self.push_left > 0)[:, None]
        self.sim.set_torso_wrench(
            self._out(xp.where(on, self.push_wrench[:, :3], 0.0)),
            self._out(xp.where(on, self.push_wrench[:, 3:], 0.0)),
        )
        self.push_left = xp.clip(self.push_left - 1, min=0)

    @staticmethod
    def _sim_randomization(dr) -> DomainRandomization:
        on = dr.enabled
        return DomainRandomization(
            link_mass_scale=dr.link_mass_scale if on else (1.0, 1.0),
            torso_payload_kg=dr.torso_payload_kg if on else (0.0, 0.0),
            hand_payload_kg=dr.hand_payload_kg if on else (0.0, 0.0),
            com_offset_m=dr.com_offset_m if on else 0.0,
            friction=dr.friction if on else (1.0, 1.0),
            restitution=dr.restitution if on else (0.0, 0.0),
            kp_scale=dr.kp_scale if on else (1.0, 1.0),
            kd_scale=dr.kd_scale if on else (1.0, 1.0),
            actuation_offset_rad=dr.actuation_offset_rad if on else 0.0,
        )

    def set_dr_level(self, level: float) -> None:
        """Scale every randomisation range (0: nominal, 1: the table); applies to envs as they reset."""
        self.dr_level = float(min(max(level, 0.0), 1.0))
        self.dr_cfg = self.dr_full.at_level(self.dr_level)
        cfg = self._sim_randomization(self.dr_cfg)
        cfg.validate()
        self.randomizer.cfg = cfg

    def curriculum_state(self) -> dict[str, float]:
        out = {"dr_level": self.dr_level, "push_level": self.push_level}
        if isinstance(self.arm_gen, RandomArmTargets):
            out["arm_range"] = self.arm_gen.factor
        return out

    def load_curriculum_state(self, state: dict[str, float]) -> None:
        if "dr_level" in state and self.dr_full.enabled:
            self.set_dr_level(state["dr_level"])
        if "arm_range" in state and isinstance(self.arm_gen, RandomArmTargets):
            self.arm_gen.factor = float(state["arm_range"])
        if "push_level" in state and self.dr_full.enabled:
            self.push_level = float(state["push_level"])

    def _sole_corners(self) -> np.ndarray:
        """(2, 4, 3) sole corner points of each foot in its body frame, from its collision geoms' boxes."""
        m = self.scene.model
        out = []
        for f in self.scene.foot_ids:
            pts = []
            for g in range(m.ngeom):
                if m.geom_bodyid[g] != f or not (m.geom_contype[g] or m.geom_conaffinity[g]):
                    continue
                c, h = m.geom_aabb[g, :3], m.geom_aabb[g, 3:]
                rot9 = np.zeros(9)
                mujoco.mju_quat2Mat(rot9, m.geom_quat[g])
                R_ = rot9.reshape(3, 3)
                for sx in (-1, 1):
                    for sy in (-1, 1):
                        for sz in (-1, 1):
                            pts.append(m.geom_pos[g] + R_ @ (c + h * np.array([sx, sy, sz])))
            if not pts:
                raise ConfigError(
                    f"robot '{self.robot.name}': foot body {m.body(f).name} has no collision geoms"
                )
            p = np.array(pts)
            lo, hi = p.min(0), p.max(0)
            out.append(
                [[lo[0], lo[1], lo[2]], [lo[0], hi[1], lo[2]], [hi[0], lo[1], lo[2]], [hi[0], hi[1], lo[2]]]
            )
        return np.array(out)

    def _state(self, qpos, qvel) -> dict[str, Any]:
        """Everything the step reads of every env, from the state ``qpos``, ``qvel`` just read."""
        xp, k, n = self.A.xp, self.k, self.num_envs
        b, d = self.scene.base_qpos_adr, self.scene.base_dof_adr
        Rb = quat_to_mat(qpos[:, b + 3 : b + 7])  # (N, 3, 3) base -> world
        base = qpos[:, b : b + 3]
        lin = xp.matmul(qvel[:, None, d : d + 3], Rb)[:, 0]  # R^T v
        ang = qvel[:, d + 3 : d + 6]
        grav = -Rb[:, 2, :]
        yaw = xp.atan2(Rb[:, 1, 0], Rb[:, 0, 0])
        q, qd = qpos[:, k.qpos_adr], qvel[:, k.dof_adr]
        xpos = self._field("xpos")
        foot_pos = xpos[:, k.foot_ids]  # (N, 2, 3)
        Rf = xp.reshape(self._field("xmat")[:, k.foot_ids], (n, 2, 3, 3))
        corners = foot_pos[:, :, None, :] + xp.matmul(
            k.foot_corners[None, ...], xp.permute_dims(Rf, (0, 1, 3, 2))
        )  # (N, 2, 4, 3)
        corner_z = corners[..., 2]
        rel_b = xp.matmul(corners - base[:, None, None, :], Rb[:, None, ...])  # base frame
        toe_heel_y = xp.stack(
            [xp.mean(rel_b[:, :, 2:, 1], axis=-1), xp.mean(rel_b[:, :, :2, 1], axis=-1)], axis=-1
        )  # (N, 2, 2)
        foot_y = xp.mean(rel_b[:, :, :, 1], axis=-1)
        knees = xpos[:, k.knee_body]  # (N, 2, 3)
        knee_y = xp.matmul(knees - base[:, None, :], Rb)[:, :, 1]
        sens = self._field("sensordata")
        contact, force = self._feet(sens)
        return {
            "lin_vel": lin, "ang_vel": ang, "gravity": grav, "yaw": yaw, "height": base[:, 2], "up": Rb[:, 2, 2],
            "q": q, "qd": qd, "q_leg": q[:, self.legs], "qd_leg": qd[:, self.legs],
            "tau_leg": self._field("actuator_force")[:, self.legs], "contact": contact, "foot_force": force,
            "foot_pos": foot_pos, "foot_z": xp.min(corner_z, axis=2), "corner_z": corner_z, "foot_y": foot_y,
            "toe_heel_y": toe_heel_y, "knee_y": knee_y, "base_pos": base,
        }  # fmt: skip

    def _feet(self, sens) -> tuple[Any, Any]:
        """Foot contacts (N, 2) bool and ground reaction forces (N, 2, 3) from the foot sensors (as the
        simulators' ``foot_contact`` and ``foot_force``)."""
        xp = self.A.xp
        a = self.scene.foot_sensor_adr
        contact = xp.stack([sens[:, i] > 0 for i in a], axis=1)
        force = -xp.stack([sens[:, i + 1 : i + 4] for i in a], axis=1)
        return contact, force

    def _reset_envs(self, ids) -> None:
        sim, A, k, n = self.sim, self.A, self.k, len(ids)
        xp = A.xp
        host_ids = A.to_numpy(ids)
        self.randomizer.apply(host_ids)
        p = self.randomizer.params  # what the critic observes of the draws, onto the environment's arrays
        for col, key, scale in ((0, "friction", 1.0), (1, "torso_payload", 0.1), (2, "kp_scale", None)):
            if key in p:
                v = p[key][host_ids]
                self.priv_params[ids, col] = A.asarray(v.mean(axis=1) if scale is None else v * scale)
        q0 = A.zeros((n, self.scene.model.nq)) + k.stand
        b = self.scene.base_qpos_adr
        dr = self.dr_cfg
        if dr.enabled:
            scale = A.uniform(*dr.init_joint_scale, size=(n, self.num_actions))
            q0[:, k.leg_qpos_adr] = k.default_leg * scale
            q0[:, b : b + 2] += A.uniform(-dr.body_displacement_m, dr.body_displacement_m, size=(n, 2))
            q0[:, b + 2] += 0.01
        yaw = A.uniform(-math.pi, math.pi, n)
        zero = xp.zeros_like(yaw)
        q0[:, b + 3 : b + 7] = xp.stack([xp.cos(yaw / 2), zero, zero, xp.sin(yaw / 2)], axis=1)
        sim.reset(self._out(ids), qpos=self._out(q0))
        sim.set_joint_torque(self._out(A.zeros((n, sim.nj))), self._out(ids))
        if dr.enabled:
            lo, hi = dr.action_lag_steps
            self.action_lag[ids] = A.integers(lo, hi + 1, n)
            sim.set_action_lag(self._out(self.action_lag[ids]), self._out(ids))
            self.imu_delay.set_lags(A.integers(dr.imu_lag_steps[0], dr.imu_lag_steps[1] + 1, n), ids)
            self.joint_delay.set_lags(A.integers(dr.joint_lag_steps[0], dr.joint_lag_steps[1] + 1, n), ids)
        self.push_phase[ids] = A.integers(0, self.push_steps, n)
        self.push_left[ids] = 0
        self.recovery.reset(ids)
        self.stepping[ids] = False
        self.commands.reset(ids)
        self.phase[ids] = A.uniform(0.0, 1.0, n)
        self.shaper.reset(ids, A.full(n, self.h_nom))
        self.segments.reset(ids)
        if self.arm_gen is not None:
            self.arm_gen.reset(ids)
        for arr in (self.actions, self.actions_prev, self.actions_prev2, self.qd_prev, self.air_time):
            arr[ids] = 0.0
        self.contact_prev[ids] = True
        self.foot_pos_prev[ids] = self._field("xpos")[ids][:, k.foot_ids]
        for v in self.ep_sums.values():
            v[ids] = 0.0
        self._ep[torch.as_tensor(host_ids) if A.is_numpy else ids] = 0
        self.v_ref[ids] = 0.0
        self.h_ref[ids] = self.h_nom
        if self.anchor_on:
            qpos = self._field("qpos")
            Rb = quat_to_mat(qpos[ids, b + 3 : b + 7])
            self.anchor_xy[ids] = qpos[ids, b : b + 2]
            self.anchor_yaw[ids] = xp.atan2(Rb[:, 1, 0], Rb[:, 0, 0])
            self.anchor_offset[ids] = 0.0

    def _readings(self, ids=None, st: dict[str, Any] | None = None) -> dict[str, Any]:
        """Unlagged sensor readings for the envs ``ids`` (all if None), from ``st`` when given, else the sim."""
        c, xp, k = self.cfg, self.A.xp, self.k
        if st is None:
            qpos, qvel = self._field("qpos"), self._field("qvel")
            if ids is not None:
                qpos, qvel = qpos[ids], qvel[ids]
            sens = self._field("sensordata")
            contact, _ = self._feet(sens if ids is None else sens[ids])
            b, d = self.scene.base_qpos_adr, self.scene.base_dof_adr
            Rb = quat_to_mat(qpos[:, b + 3 : b + 7])
            lin = xp.matmul(qvel[:, None, d : d + 3], Rb)[:, 0]
            st = {"ang_vel": qvel[:, d + 3 : d + 6], "gravity": -Rb[:, 2, :], "q": qpos[:, k.qpos_adr],
                  "qd": qvel[:, k.dof_adr], "lin_vel": lin, "height": qpos[:, b + 2], "contact": contact}  # fmt: skip
        jo = k.obs_joints
        return {
            "imu": xp.concat([st["ang_vel"] * c.ang_vel_scale, st["gravity"]], axis=1),
            "joints": xp.concat(
                [st["q"][:, jo] - k.default_obs, st["qd"][:, jo] * c.joint_vel_scale], axis=1
            ),
            "lin_vel": st["lin_vel"],
            "height": st["height"],
            "contact": st["contact"],
        }

    def _observe(self, reset_ids, fresh: bool, st: dict[str, Any] | None = None) -> TensorDict:
        """Observations after a step (``st``: the pre-reset state of every env; reset envs are re-read)."""
        A, xp = self.A, self.A.xp
        if fresh:
            r = self._readings()
            all_ids = A.arange(self.num_envs)
            self.imu_delay.reset(all_ids, r["imu"])
            self.joint_delay.reset(all_ids, r["joints"])
        else:
            r = self._readings(st=st)
            if len(reset_ids):
                r = {key: A.copy(v) for key, v in r.items()}
                fresh_rows = self._readings(reset_ids)
                for key, v in fresh_rows.items():
                    r[key][reset_ids] = v
            self.imu_delay.push(r["imu"])
            self.joint_delay.push(r["joints"])
            if len(reset_ids):
                self.imu_delay.reset(reset_ids, r["imu"][reset_ids])
                self.joint_delay.reset(reset_ids, r["joints"][reset_ids])
        parts = [self.commands.observation]
        if self.gait_on:
            parts.append(self.gait_clock())
        frame = xp.concat(parts + [self.imu_delay.get(), self.joint_delay.get(), self.actions], axis=1)
        self.obs_hist[:, 1:] = A.copy(self.obs_hist[:, :-1])
        self.obs_hist[:, 0] = frame
        rid = A.arange(self.num_envs) if fresh else reset_ids
        if len(rid):
            self.obs_hist[rid] = xp.astype(frame[rid][:, None, :], self.obs_hist.dtype)
        n = self.num_envs
        priv = A.zeros((n, 20 + self.extra_dim), dtype=xp.float32)
        priv[:, 0:3] = r["lin_vel"] * 2.0
        priv[:, 3] = r["height"] - self.h_nom
        priv[:, 4:6] = xp.astype(r["contact"], priv.dtype)
        priv[:, 6:9] = self.v_ref
        priv[:, 9] = self.h_ref - self.h_nom
        priv[:, 10:16] = r["imu"]
        priv[:, 16:19] = self.priv_params
        priv[:, 19] = self.action_lag / 8.0
        policy = xp.reshape(self.obs_hist, (n, -1))
        if self.extra_dim:  # the station offset: the critic's always, the actor's while the command is still
            priv[:, 20:] = self.anchor_offset
            still = ~moving(self.commands.observation, self.cfg.commands.mode)
            policy = xp.concat([policy, xp.astype(self.anchor_offset * still[:, None], policy.dtype)], axis=1)
        if A.is_numpy:
            policy, priv = torch.from_numpy(policy.copy()), torch.from_numpy(priv)
        else:
            policy = policy.clone()
        return TensorDict({"policy": policy, "privileged": priv}, batch_size=[n], device=self.device)

    def gait_clock(self):
        """(N, 2) sin and cos of the stride phase while a flag is on, zeros while standing."""
        xp = self.A.xp
        ang = 2 * math.pi * self.phase[:, None]
        return xp.concat([xp.sin(ang), xp.cos(ang)], axis=1) * self.stepping[:, None]

    def _log(self, st, flags, v_ref, done, time_out, fell, broken) -> dict[str, Any]:
        """Per-step statistics; on torch, 0-d tensors on the device, which rsl-rl averages (the conditions
        that choose which keys to log each read one flag back)."""
        A, xp = self.A, self.A.xp
        val = float if A.is_numpy else (lambda x: x)
        log: dict[str, Any] = {}
        ep = self._ep.numpy() if A.is_numpy else self._ep
        if xp.any(done):
            ep_s = self.cfg.episode_s
            for name, v in self.ep_sums.items():
                log[f"Episode_Reward/{name}"] = val(xp.mean(v[done]) / ep_s)
            log["Episode/fall_rate"] = val(xp.mean(xp.astype(fell[done], A.float)))
            log["Episode/length_s"] = val(xp.mean(xp.astype(ep[done], A.float)) * self.dt)
        self.nan_resets = self.nan_resets + xp.sum(broken)
        self.total_falls = self.total_falls + xp.sum(fell)
        log["Metrics/alive_s"] = val(xp.mean(xp.astype(ep, A.float)) * self.dt)
        log["Metrics/nan_resets"] = val(xp.astype(xp.asarray(self.nan_resets), A.float))
        log["Metrics/falls_total"] = val(xp.astype(xp.asarray(self.total_falls), A.float))
        # commanded-direction progress: speed along the flag over the reference speed, per axis
        meas = xp.stack([st["lin_vel"][:, 0], st["lin_vel"][:, 1], st["ang_vel"][:, 2]], axis=1)
        for i, ax in enumerate(("x", "y", "yaw")):
            on = (flags[:, i] != 0) & (xp.abs(v_ref[:, i]) > 0.05)
            if xp.any(on):
                log[f"Metrics/progress_{ax}"] = val(
                    xp.sum(meas[on, i] * xp.sign(v_ref[on, i])) / xp.sum(xp.abs(v_ref[on, i]))
                )
                log[f"Metrics/track_err_{ax}"] = val(xp.mean(xp.abs(meas[on, i] - v_ref[on, i])))
        still = ~xp.any(flags != 0, axis=1)
        if xp.any(still):
            log["Metrics/still_speed"] = val(xp.mean(xp.linalg.vector_norm(st["lin_vel"][still, :2], axis=1)))
        if isinstance(self.arm_gen, RandomArmTargets):
            log["Curriculum/arm_range"] = float(self.arm_gen.factor)
        log["Curriculum/dr_level"] = float(self.dr_level)
        log["Curriculum/push_level"] = float(self.push_level)
        if self.recovery.enabled:
            log["Episode/recovering"] = val(
                xp.mean(xp.astype(self.stepping & ~xp.any(flags != 0, axis=1), A.float))
            )
        return log

    def _update_curriculum(self, fell) -> None:
        """Every 2 s of simulated time across all envs: if falls are rare enough that the expected lifetime
        (env-steps per fall) exceeds ``curriculum_episode_frac * episode_s``, widen the arm range and raise the
        randomisation level. ``fell`` (N,) bool: the envs that fell this step (summed on their device, read
        once per check)."""
        c = self.curriculum
        c["falls"] = c["falls"] + self.A.xp.sum(fell)
        c["env_steps"] += self.num_envs
        if c["env_steps"] < self.num_envs * int(round(2.0 / self.dt)):
            return
        lifetime_s = c["env_steps"] * self.dt / max(int(c["falls"]), 1)
        if lifetime_s >= self.cfg.curriculum_episode_frac * self.cfg.episode_s:
            if isinstance(self.arm_gen, RandomArmTargets):
                self.arm_gen.factor = min(1.0, self.arm_gen.factor + self.cfg.arms.curriculum_step)
            if self.dr_full.enabled and self.dr_level < 1.0:
                self.set_dr_level(self.dr_level + self.dr_full.curriculum_step)
            if self.dr_full.enabled and self.push_level < 1.0:
                self.push_level = min(1.0, self.push_level + self.dr_full.curriculum_step)
        c["falls"] = c["env_steps"] = 0

    def _build_mirror(self, model) -> Mirror | None:
        robot = self.robot
        try:
            jp, js = joint_mirror(model, robot.actuated_joints[: len(self.obs_joints)])
            ap, asg = joint_mirror(model, robot.legs)
        except ConfigError:
            return None
        Jo = len(self.obs_joints)
        # frame: u(4) | clock(2, when on) | w(3) g(3) | q(Jo) qd(Jo) | a(L)
        # mirroring swaps the legs, i.e. shifts the stride phase by half a period: the clock changes sign
        clock = 2 if self.gait_on else 0
        perm = list(range(4 + clock + 6))
        sign = [1.0, -1.0, -1.0, 1.0] + [-1.0] * clock + [-1.0, 1.0, -1.0, 1.0, -1.0, 1.0]
        off = 10 + clock
        perm += [off + int(p) for p in jp]
        sign += list(js)
        perm += [off + Jo + int(p) for p in jp]
        sign += list(js)
        perm += [off + 2 * Jo + int(p) for p in ap]
        sign += list(asg)
        F = self.frame_dim
        H = self.cfg.history
        pperm = np.concatenate([np.array(perm) + h * F for h in range(H)])
        psign = np.tile(np.array(sign), H)
        # privileged: lin(3) dh(1) contacts(2) vref(3) dhref(1) w(3) g(3) friction payload kp lag
        vperm = [0, 1, 2, 3, 5, 4, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15, 16, 17, 18, 19]
        vsign = [1, -1, 1, 1, 1, 1, 1, -1, -1, 1, -1, 1, -1, 1, -1, 1, 1, 1, 1, 1]
        if self.extra_dim:  # the station offset (x, y, yaw) after the history and after the privileged terms
            pperm = np.concatenate([pperm, H * F + np.arange(3)])
            psign = np.concatenate([psign, [1.0, -1.0, -1.0]])
            vperm += [20, 21, 22]
            vsign += [1, -1, -1]
        return Mirror(pperm, psign, np.array(vperm), np.array(vsign, dtype=float), ap, asg)

    # ------------------------------------------------------------------ layout (for the sidecar)
    def observation_layout(self) -> list[dict[str, Any]]:
        Jo = len(self.obs_joints)
        cmd = (
            ["s_x", "s_y", "s_psi", "h_star"]
            if self.cfg.commands.mode == "discrete"
            else ["v_x", "v_y", "w_z", "h_star"]
        )
        clock = (
            [{"name": "gait_clock", "size": 2, "fields": ["sin", "cos"], "scale": 1.0,
              "period_s": self.cfg.gait_period_s, "stance": self.cfg.gait_stance, "zero_when_still": True,
              "reference_rad": self.cfg.gait_reference_rad, "sweep_rad": list(self.cfg.gait_sweep_rad),
              "sweep_speed": list(self.cfg.commands.cruise),
              "recovery": {"tilt": self.cfg.recovery_tilt, "rate": self.cfg.recovery_rate,
                           "hold_s": self.cfg.recovery_hold_s, "capture": self.cfg.recovery_capture,
                           "baseline_s": self.cfg.recovery_baseline_s,
                           "baseline_posture": self.cfg.recovery_baseline_posture,
                           "release_tilt": self.cfg.recovery_release_tilt}}]
            if self.gait_on else []
        )  # fmt: skip
        return [
            {"name": "command", "size": 4, "fields": cmd, "scale": 1.0},
            *clock,
            {"name": "base_ang_vel", "size": 3, "scale": self.cfg.ang_vel_scale, "frame": "base"},
            {"name": "projected_gravity", "size": 3, "scale": 1.0, "frame": "base"},
            {"name": "joint_pos_minus_default", "size": Jo, "scale": 1.0},
            {"name": "joint_vel", "size": Jo, "scale": self.cfg.joint_vel_scale},
            {"name": "previous_action", "size": self.num_actions, "scale": 1.0},
        ]

    def observation_extras(self) -> list[dict[str, Any]]:
        """The sidecar's ``observation.extra``: blocks appended once after the history."""
        if not self.extra_dim:
            return []
        return [{"name": "station_offset", "size": 3, "fields": ["x", "y", "yaw"], "frame": "heading",
                 "scale": list(STATION_SCALE), "leash_m": ANCHOR_LEASH_M, "leash_rad": ANCHOR_LEASH_RAD,
                 "zero_when_moving": True, "needs": "odometry"}]  # fmt: skip

    def close(self) -> None:
        pass
