"""Typed configs of the LMO stage and the registry of named controllers.

A controller (``lmo``, ``velocity`` and the ablations) is a factory of per-stage environment defaults;
the user's ``--config`` file may override any field of a stage (``stage1: {...}``, ``stage2: {...}``), and the
command line overrides the training options. Everything is validated in one place with one-line errors.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from wbvla_cli.config import require, suggest
from wbvla_cli.errors import ConfigError
from wbvla_cli.lmo.commands import CommandConfig, ShapingConfig
from wbvla_cli.lmo.rewards import GAIT_WEIGHTS, PAPER_WEIGHTS, TERMS, RewardParams
from wbvla_cli.lmo.runtime import BASELINE_POSTURES

BACKENDS = ("mujoco", "warp")  # the batched simulators (sim/warp_backend.py make_sim)


@dataclass(frozen=True)
class LmoRandomization:
    """The paper's domain-randomisation table (App. A.2). Lags are in physics steps (5 ms at the default timestep)."""

    enabled: bool = True
    torque_injection: float = 0.05  # per-step additive torque, fraction of each leg joint's torque limit
    actuation_offset_rad: float = 0.05
    link_mass_scale: tuple[float, float] = (0.8, 1.2)
    com_offset_m: float = 0.1  # torso COM displacement, per axis
    body_displacement_m: float = 0.1  # initial base position offset in x and y
    friction: tuple[float, float] = (0.1, 3.0)
    restitution: tuple[float, float] = (0.0, 1.0)
    torso_payload_kg: tuple[float, float] = (-5.0, 10.0)
    hand_payload_kg: tuple[float, float] = (-0.1, 0.3)
    kp_scale: tuple[float, float] = (0.9, 1.1)
    kd_scale: tuple[float, float] = (0.9, 1.1)
    init_joint_scale: tuple[float, float] = (0.8, 1.2)
    push_velocity_mps: float = 0.5
    push_interval_s: float = 4.0
    # pushes as the CoM-sway protocol applies them: a horizontal force up to push_force_n (uniform direction and
    # magnitude) and a yaw torque up to push_torque_nm (uniform in +-), on the torso for push_duration_s, every
    # push_interval_s; scaled by a push level that starts at push_curriculum_start and rises with the other
    # curricula. 0 N and 0 N m: none (the velocity kicks above are the paper's table)
    push_force_n: float = 0.0
    push_torque_nm: float = 0.0
    push_duration_s: float = 0.2
    push_curriculum_start: float = 1.0
    action_lag_steps: tuple[int, int] = (2, 8)
    joint_lag_steps: tuple[int, int] = (0, 8)
    imu_lag_steps: tuple[int, int] = (1, 10)
    # curriculum: every range is interpolated from the nominal value (level 0) to the table's (level 1);
    # the level rises by curriculum_step whenever the expected episode lifetime exceeds the curriculum target
    curriculum_start: float = 1.0
    curriculum_step: float = 0.05

    def validate(self) -> None:
        for name in ("link_mass_scale", "friction", "restitution", "torso_payload_kg", "hand_payload_kg",
                     "kp_scale", "kd_scale", "init_joint_scale", "action_lag_steps", "joint_lag_steps", "imu_lag_steps"):  # fmt: skip
            lo, hi = getattr(self, name)
            require(lo <= hi, f"dr.{name}: low {lo} is above high {hi}")
        require(self.friction[0] > 0, "dr.friction must be positive")
        require(
            0.0 <= self.restitution[0] and self.restitution[1] <= 1.0, "dr.restitution must lie in [0, 1]"
        )
        require(
            min(self.action_lag_steps + self.joint_lag_steps + self.imu_lag_steps) >= 0,
            "dr lags must be >= 0",
        )
        require(
            max(self.action_lag_steps + self.joint_lag_steps + self.imu_lag_steps) <= 40,
            "dr lags must be <= 40 steps",
        )
        require(self.push_interval_s > 0, "dr.push_interval_s must be > 0")
        require(
            self.push_force_n >= 0 and self.push_torque_nm >= 0,
            "dr.push_force_n and push_torque_nm must be >= 0",
        )
        require(
            not (self.push_force_n or self.push_torque_nm) or 0 < self.push_duration_s < self.push_interval_s,
            "dr.push_duration_s must lie in (0, push_interval_s)",
        )
        require(0.0 <= self.push_curriculum_start <= 1.0, "dr.push_curriculum_start must lie in [0, 1]")
        require(0.0 <= self.curriculum_start <= 1.0, "dr.curriculum_start must lie in [0, 1]")

    def at_level(self, level: float) -> LmoRandomization:
        """The ranges scaled toward their nominal values: level 0 is no randomisation, 1 the table."""
        from dataclasses import replace

        if level >= 1.0:
            return self

        def span(lo_hi, nominal):
            return (nominal + level * (lo_hi[0] - nominal), nominal + level * (lo_hi[1] - nominal))

        def lags(lo_hi):
            return (int(round(level * lo_hi[0])), int(round(level * lo_hi[1])))

        return replace(
            self,
            torque_injection=level * self.torque_injection,
            actuation_offset_rad=level * self.actuation_offset_rad,
            link_mass_scale=span(self.link_mass_scale, 1.0),
            com_offset_m=level * self.com_offset_m,
            body_displacement_m=level * self.body_displacement_m,
            friction=span(self.friction, 1.0),
            restitution=span(self.restitution, 0.0),
            torso_payload_kg=span(self.torso_payload_kg, 0.0),
            hand_payload_kg=span(self.hand_payload_kg, 0.0),
            kp_scale=span(self.kp_scale, 1.0),
            kd_scale=span(self.kd_scale, 1.0),
            init_joint_scale=span(self.init_joint_scale, 1.0),
            push_velocity_mps=level * self.push_velocity_mps,
            action_lag_steps=lags(self.action_lag_steps),
            joint_lag_steps=lags(self.joint_lag_steps),
            imu_lag_steps=lags(self.imu_lag_steps),
        )


@dataclass(frozen=True)
class ArmConfig:
    """What drives the arms: ``random`` pose targets (Stage I), ``clips`` (Stage II), or ``default`` (held)."""

    mode: str = "random"
    interval_s: float = 1.0
    curriculum_start: float = 0.1
    curriculum_step: float = 0.05
    clip_file: str | None = None  # aligned_joints.h5 layout; None: the built-in library
    segment_s: tuple[float, float] = (0.8, 2.5)
    rate: tuple[float, float] = (0.8, 1.5)
    rate_jitter: float = 0.25
    noise_std: float = 0.05
    amplitude: tuple[float, float] = (1.0, 1.0)  # clips: scale about the default pose, drawn per segment

    def validate(self) -> None:
        require(
            self.mode in ("random", "clips", "default"),
            f"arms.mode must be random, clips or default (got {self.mode!r})",
        )
        require(self.interval_s > 0, "arms.interval_s must be > 0")
        require(
            0.0 < self.amplitude[0] <= self.amplitude[1] <= 3.0,
            f"arms.amplitude must be a range low <= high in (0, 3] (got {list(self.amplitude)})",
        )
        require(0.0 <= self.curriculum_start <= 1.0, "arms.curriculum_start must lie in [0, 1]")


@dataclass(frozen=True)
class LmoEnvConfig:
    robot: str = "x2"
    controller: str = "lmo"
    stage: int = 1
    num_envs: int = 1024
    threads: int = 2
    backend: str = "mujoco"  # the batched simulator: mujoco (C, CPU threads) or warp (MuJoCo Warp)
    sim_device: str = "auto"  # warp: auto (CUDA if any), cpu, cuda or cuda:N (one per process under torchrun)
    # the environment's own arithmetic (commands, references, rewards, observations): auto is numpy next to
    # the C backend and torch on the simulator's device next to warp; torch on the C backend shares its memory
    arrays: str = "auto"
    decimation: int = 4
    episode_s: float = 20.0
    action_scale: float = 0.25
    history: int = 5
    # the gait clock (a wbvla addition for sample efficiency, docs/lmo.md): period of one stride, the share
    # of it each foot is in stance; 0 disables the clock, its observation and its two reward terms
    gait_period_s: float = 0.0
    gait_stance: float = 0.6
    # a stepping reference added to the leg PD targets while a flag is on (needs the clock): the swing leg's
    # knee flexes by up to this many radians (hip and ankle pitch by half of it each, keeping the sole level);
    # the policy's actions are residuals about it. 0: none
    gait_reference_rad: float = 0.0
    # the reference's directional sweep (hip pitch, roll, yaw amplitudes in rad at the cruise command): the
    # feet travel with the command, as far as the stance foot moves against the body at the cruise speed
    # (docs/lmo.md); (0, 0, 0): lift only
    gait_sweep_rad: tuple[float, float, float] = (0.0, 0.0, 0.0)
    # recovery stepping (lmo/runtime.py RecoveryLatch): the clock and the reference's lift also run at a zero
    # command while the IMU reports a disturbance, |g_xy| above recovery_tilt or |w| above recovery_rate rad/s,
    # and for recovery_hold_s after; the gait and stand-still terms then treat the robot as stepping. 0: off
    recovery_tilt: float = 0.0
    recovery_rate: float = 0.0
    recovery_hold_s: float = 0.8
    # capture stepping: while recovering at a zero command the reference's sweep steps where the base tilts,
    # direction (x, y) = recovery_capture * (g_x, g_y) of the projected gravity (a forward lean steps forward),
    # so a push is caught by a step toward it rather than by stepping in place. 0: in place
    recovery_capture: float = 0.0
    # the tilt is measured from the projected gravity averaged over recovery_baseline_s (exponentially), not
    # from upright: a push still trips the latch, the lean a posture holds (a squat reaching down) does not.
    # 0: from upright
    recovery_baseline_s: float = 0.0
    # where the baseline applies: "any" posture, or only while "squat"ting (the commanded h* more than
    # SQUAT_MARGIN_M below nominal; standing, the tilt is from upright, so pushes keep the upright latch)
    recovery_baseline_posture: str = "any"
    # hysteresis: once tripped, the latch stays on while the tilt is above recovery_release_tilt (below
    # recovery_tilt), so a recovery is not cut off while the robot still leans. 0: recovery_tilt
    recovery_release_tilt: float = 0.0
    # the station offset in the actor's observation (lmo/runtime.py StationOffset): where the shaped reference,
    # integrated from the last reset, puts the base against where odometry has it, in the base's heading frame,
    # appended after the history while the command is still (zeros while it asks for motion), and to the
    # critic's always; a robot then needs odometry. Discrete commands need a fixed goal speed (a drawn one is
    # not observed, so a robot could not rebuild the reference)
    observe_anchor: bool = False
    ang_vel_scale: float = 0.25
    joint_vel_scale: float = 0.05
    qd_limit: float = 20.0
    terminate_tilt_cos: float = 0.5  # fall when the base z axis is more than 60 degrees from vertical
    terminate_height_frac: float = 0.5  # fall when the pelvis is below this fraction of its standing height
    curriculum_episode_frac: float = (
        0.8  # curricula advance while the expected lifetime exceeds this x episode_s
    )
    commands: CommandConfig = field(default_factory=CommandConfig)
    shaping: ShapingConfig = field(default_factory=ShapingConfig)
    reward_weights: dict[str, float] = field(default_factory=dict)  # overrides of the stage's paper weights
    reward_params: RewardParams = field(default_factory=RewardParams)
    dr: LmoRandomization = field(default_factory=LmoRandomization)
    arms: ArmConfig = field(default_factory=ArmConfig)
    seed: int = 0

    def validate(self) -> None:
        require(self.stage in (1, 2), f"stage must be 1 or 2 (got {self.stage})")
        require(self.num_envs >= 1, "num_envs must be >= 1")
        require(self.threads >= 1, "threads must be >= 1")
        require(self.backend in BACKENDS, f"backend must be {' or '.join(BACKENDS)} (got {self.backend!r})")
        require(
            self.arrays in ("auto", "numpy", "torch"),
            f"arrays must be auto, numpy or torch (got {self.arrays!r})",
        )
        require(
            not (self.arrays == "numpy" and self.backend == "warp"),
            "the warp backend's environment runs on torch",
        )
        require(self.history >= 1, "history must be >= 1")
        require(self.episode_s > 0, "episode_s must be > 0")
        require(self.action_scale > 0, "action_scale must be > 0")
        require(
            self.gait_period_s == 0 or 0.3 <= self.gait_period_s <= 2.0,
            "gait_period_s must be 0 or in [0.3, 2]",
        )
        require(0.3 <= self.gait_stance <= 0.9, "gait_stance must lie in [0.3, 0.9]")
        require(0.0 <= self.gait_reference_rad <= 1.2, "gait_reference_rad must lie in [0, 1.2]")
        require(
            len(self.gait_sweep_rad) == 3 and all(0.0 <= x <= 0.5 for x in self.gait_sweep_rad),
            "gait_sweep_rad must be three amplitudes in [0, 0.5] (hip pitch, roll, yaw)",
        )
        require(
            not any(self.gait_sweep_rad) or self.gait_reference_rad > 0,
            "gait_sweep_rad needs gait_reference_rad > 0",
        )
        require(
            self.gait_reference_rad == 0 or self.gait_period_s > 0,
            "gait_reference_rad needs gait_period_s > 0",
        )
        require(
            self.recovery_tilt >= 0 and self.recovery_rate >= 0,
            "recovery_tilt and recovery_rate must be >= 0",
        )
        require(
            not (self.recovery_tilt or self.recovery_rate) or self.gait_reference_rad > 0,
            "recovery stepping (recovery_tilt, recovery_rate) needs gait_reference_rad > 0",
        )
        require(self.recovery_hold_s >= 0, "recovery_hold_s must be >= 0")
        require(self.recovery_baseline_s >= 0, "recovery_baseline_s must be >= 0")
        require(0 <= self.recovery_release_tilt <= self.recovery_tilt,
                "recovery_release_tilt must be between 0 and recovery_tilt")  # fmt: skip
        require(self.recovery_baseline_posture in BASELINE_POSTURES,
                f"recovery_baseline_posture must be one of {', '.join(BASELINE_POSTURES)}")  # fmt: skip
        require(
            self.recovery_capture >= 0
            and (
                self.recovery_capture == 0
                or (self.recovery_tilt > 0 or self.recovery_rate > 0)
                and any(self.gait_sweep_rad)
            ),
            "recovery_capture must be >= 0 and needs recovery stepping (recovery_tilt or recovery_rate) and a sweep",
        )
        require(
            not self.observe_anchor or self.commands.mode == "velocity" or self.commands.goal == "fixed",
            "observe_anchor needs velocity commands, or discrete ones with a fixed goal speed (commands.goal)",
        )
        for k in self.reward_weights:
            if k not in TERMS:
                raise ConfigError(f"unknown reward term '{k}'{suggest(k, TERMS)}")
        require(
            self.commands.mode in ("discrete", "velocity"),
            f"commands.mode must be discrete or velocity (got {self.commands.mode!r})",
        )
        require(
            self.commands.goal in ("uniform", "fixed"),
            f"commands.goal must be uniform or fixed (got {self.commands.goal!r})",
        )
        aw = self.commands.axis_weights
        require(
            len(aw) == 3 and all(x >= 0 for x in aw) and sum(aw) > 0,
            f"commands.axis_weights must be three weights >= 0, not all 0 (got {list(aw)})",
        )
        require(0 < self.shaping.smoothing <= 1, "shaping.smoothing must lie in (0, 1]")
        require(self.shaping.alpha > 0, "shaping.alpha must be > 0")
        self.dr.validate()
        self.arms.validate()

    def weights(self) -> dict[str, float]:
        w = {k: v[self.stage - 1] for k, v in PAPER_WEIGHTS.items()}
        if self.gait_period_s > 0:
            w.update({k: v[self.stage - 1] for k, v in GAIT_WEIGHTS.items()})
        w.update(self.reward_weights)
        return w


# ---------------------------------------------------------------- controllers
@dataclass(frozen=True)
class Controller:
    name: str
    description: str
    stages: tuple[int, ...]
    family: str  # "lmo" or "velocity": what a --init run must match

    def stage_defaults(self, stage: int) -> dict[str, Any]:
        """Overrides of :class:`LmoEnvConfig`'s defaults for one stage of this controller."""
        d: dict[str, Any] = {"controller": self.name, "stage": stage}
        if stage == 1:
            d["commands"] = {"goal": "uniform"}
            d["arms"] = {"mode": "random"}
            d["dr"] = {"curriculum_start": 0.0}  # Stage I grows the randomisation from none to the table
        else:
            d["commands"] = {"goal": "fixed"}
            d["arms"] = {"mode": "clips"}
            # Stage II: stronger and more frequent pushes, heavier payload variation (App. A.2)
            d["dr"] = {"push_velocity_mps": 0.8, "push_interval_s": 3.0, "torso_payload_kg": [-5.0, 15.0],
                       "hand_payload_kg": [-0.1, 0.6]}  # fmt: skip
        if self.family == "velocity":
            d["commands"] = {"mode": "velocity", "goal": "uniform", "p_still": 0.1}
            d["reward_weights"] = {"stand_still": 0.0, "direction": 0.0}
        if self.name == "lmo-no-dir":
            d["reward_weights"] = {"direction": 0.0}
        return d


CONTROLLERS: dict[str, Controller] = {
    c.name: c
    for c in (
        Controller("lmo", "the full method: discrete commands, Stage I then Stage II", (1, 2), "lmo"),
        Controller("velocity", "HOMIE-style continuous velocity-and-height tracker (the vel.-based baseline)", (1, 2), "velocity"),
        Controller("lmo-no-dir", "LMO without the directional-accuracy term J_dir", (1, 2), "lmo"),
        Controller("lmo-no-stage1", "LMO trained with Stage II alone, from scratch", (2,), "lmo"),
        Controller("lmo-no-stage2", "LMO with Stage I alone", (1,), "lmo"),
    )
}  # fmt: skip


def get_controller(name: str) -> Controller:
    if name not in CONTROLLERS:
        raise ConfigError(
            f"unknown controller '{name}'{suggest(name, CONTROLLERS)}; controllers: {', '.join(CONTROLLERS)}"
        )
    return CONTROLLERS[name]


@dataclass(frozen=True)
class PPOConfig:
    num_steps_per_env: int = 24
    learning_rate: float = 1e-3
    num_learning_epochs: int = 5
    num_mini_batches: int = 4
    clip_param: float = 0.2
    entropy_coef: float = 0.005
    gamma: float = 0.99
    lam: float = 0.95
    desired_kl: float = 0.01
    max_grad_norm: float = 1.0
    init_std: float = 0.8
    hidden_dims: tuple[int, ...] = (256, 128, 64)
    activation: str = "elu"
    symmetry: bool = True
    obs_normalization: bool = True

    def validate(self) -> None:
        require(self.num_steps_per_env >= 1, "ppo.num_steps_per_env must be >= 1")
        require(self.learning_rate > 0, "ppo.learning_rate must be > 0")
        require(
            self.num_mini_batches >= 1 and self.num_learning_epochs >= 1,
            "ppo epochs and mini-batches must be >= 1",
        )
        require(self.init_std > 0, "ppo.init_std must be > 0")
        require(
            len(self.hidden_dims) >= 1 and min(self.hidden_dims) >= 1,
            "ppo.hidden_dims must be positive sizes",
        )


@dataclass(frozen=True)
class TrainLmoConfig:
    robot: str = "x2"
    controller: str = "lmo"
    stages: tuple[int, ...] = (1,)
    init: str | None = None
    iterations: int = 100
    iterations_stage2: int | None = None  # Stage II's own budget when chained (default: iterations)
    num_envs: int = 1024
    threads: int = 2
    backend: str = "mujoco"
    arm_motion: str | None = None
    checkpoint_every: int = 25
    seed: int = 0
    device: str = "cpu"
    ppo: PPOConfig = field(default_factory=PPOConfig)
    stage1: dict[str, Any] = field(default_factory=dict)  # overrides of LmoEnvConfig for Stage I
    stage2: dict[str, Any] = field(default_factory=dict)

    def validate(self) -> None:
        ctrl = get_controller(self.controller)
        require(len(self.stages) >= 1, "stages must name at least one stage")
        require(all(s in (1, 2) for s in self.stages), f"stages must be 1 and/or 2 (got {list(self.stages)})")
        require(list(self.stages) == sorted(set(self.stages)), "stages must be increasing, e.g. 1,2")
        bad = [s for s in self.stages if s not in ctrl.stages]
        if bad:
            raise ConfigError(
                f"controller '{ctrl.name}' has no stage {bad[0]} (its stages: {', '.join(map(str, ctrl.stages))})"
            )
        if self.init is None and self.stages[0] == 2 and ctrl.name != "lmo-no-stage1":
            raise ConfigError(
                f"stage 2 of '{ctrl.name}' starts from a Stage I policy: pass --init RUN (or --stages 1,2)"
            )
        require(self.iterations >= 1, f"iterations must be >= 1 (got {self.iterations})")
        require(
            self.iterations_stage2 is None or self.iterations_stage2 >= 1, "iterations_stage2 must be >= 1"
        )
        require(self.num_envs >= 2, f"num_envs must be >= 2 (got {self.num_envs})")
        require(self.threads >= 1, f"threads must be >= 1 (got {self.threads})")
        require(self.checkpoint_every >= 1, "checkpoint_every must be >= 1")
        self.ppo.validate()
        for s in (1, 2):
            self.env_config(s)  # validates the overrides (unknown keys, bad values)

    def stage_iterations(self, stage: int) -> int:
        return self.iterations_stage2 if (stage == 2 and self.iterations_stage2) else self.iterations

    def env_config(self, stage: int) -> LmoEnvConfig:
        from wbvla_cli.config import build

        ctrl = get_controller(self.controller)
        base = ctrl.stage_defaults(stage)
        common: dict[str, Any] = {
            "robot": self.robot,
            "num_envs": self.num_envs,
            "threads": self.threads,
            "backend": self.backend,
            "seed": self.seed + stage,
        }
        if self.arm_motion:
            common["arms"] = {"clip_file": self.arm_motion}
        user = self.stage1 if stage == 1 else self.stage2
        merged = _deep_merge(_deep_merge(base, common), user)
        return build(LmoEnvConfig, merged, prefix=f"stage{stage}.")


def _deep_merge(a: dict[str, Any], b: dict[str, Any]) -> dict[str, Any]:
    out = dict(a)
    for k, v in b.items():
        if isinstance(v, dict) and isinstance(out.get(k), dict):
            out[k] = _deep_merge(out[k], v)
        else:
            out[k] = v
    return out
