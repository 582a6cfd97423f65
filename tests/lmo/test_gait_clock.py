"""The gait clock (a wbvla addition, off by default): observation, mirror, reward terms, and the runtime's copy."""

from __future__ import annotations

import math

import numpy as np
import torch

from wbvla_cli.lmo import rewards as R
from wbvla_cli.lmo.config import PPOConfig, TrainLmoConfig
from wbvla_cli.lmo.env import LmoEnv
from wbvla_cli.lmo.export import ExportedPolicy, export_policy
from wbvla_cli.lmo.runtime import PolicyRunner, RobotState
from wbvla_cli.lmo.train import make_runner


def _env(period: float, n: int = 4) -> LmoEnv:
    return LmoEnv(TrainLmoConfig(num_envs=n, threads=1, stage1={"gait_period_s": period}).env_config(1))


def test_the_clock_adds_two_observation_dims_and_two_terms_only_when_on():
    off, on = _env(0.0), _env(0.8)
    assert on.frame_dim == off.frame_dim + 2
    assert sum(f["size"] for f in on.observation_layout()) == on.frame_dim
    assert [f["name"] for f in on.observation_layout()][:2] == ["command", "gait_clock"]
    assert {"gait_contact", "swing_height"} <= set(on.weights) and not {"gait_contact", "swing_height"} & set(
        off.weights
    )


def test_clock_runs_while_moving_and_is_zero_while_still():
    env = _env(0.8, n=2)
    env.commands.flags[0] = [1.0, 0.0, 0.0]
    env.commands.flags[1] = [0.0, 0.0, 0.0]
    p0 = env.phase.copy()
    env.step(torch.zeros(2, env.num_actions))
    assert np.allclose((env.phase - p0) % 1.0, 0.02 / 0.8)
    clock = env.gait_clock()
    assert np.all(clock[1] == 0.0)
    assert np.allclose(clock[0], [math.sin(2 * math.pi * env.phase[0]), math.cos(2 * math.pi * env.phase[0])])


def test_mirroring_negates_the_clock():
    env = _env(0.8)
    m = env.mirror
    assert m is not None
    # frame layout: command (4) then the clock (2)
    assert list(m.policy_perm[4:6]) == [4, 5] and list(m.policy_sign[4:6]) == [-1.0, -1.0]
    # an involution, as the symmetry augmentation needs
    perm, sign = m.policy_perm, m.policy_sign
    x = np.random.default_rng(0).normal(size=len(perm))
    y = (x[perm] * sign)[perm] * sign
    assert np.allclose(x, y)


def _state(contact, stance, moving, foot_z):
    n = len(contact)
    z = np.zeros((n, 3))
    return R.RewardState(dt=0.02, lin_vel=z, ang_vel=z, gravity=z, v_ref=z, base_height=np.zeros(n), h_ref=np.zeros(n),
                         moving=np.array(moving), q=None, qd=None, qd_prev=None, q_default=None, q_target=None,
                         q_lower=None, q_upper=None, qd_limit=None, tau=None, tau_limit=None, kp=None, knee_ref=None,
                         knee_idx=None, hip_idx=None, ankle_idx=None, roll_idx=None, action=None, action_prev=None,
                         action_prev2=None, foot_contact=np.array(contact), first_contact=None, air_time=None,
                         foot_z=np.array(foot_z), foot_vel=None, foot_force=None, foot_corner_z=None, foot_y=None,
                         foot_toe_heel_y=None, knee_y=None, j_dir=None, stance_ref=np.array(stance))  # fmt: skip


def test_gait_terms_by_hand():
    s = _state(contact=[[True, False], [True, True]], stance=[[True, False], [True, False]], moving=[True, True],
               foot_z=[[0.0, 0.05], [0.0, 0.0]])  # fmt: skip
    p = R.RewardParams()
    assert R.gait_contact(s, p).tolist() == [2.0, 1.0]
    # the swing foot of env 0 is 3 cm short of 8 cm, env 1's swing foot is still on the ground (8 cm short)
    assert np.allclose(R.swing_height(s, p), [0.03**2, 0.08**2])
    s.moving = np.array([False, False])
    assert np.allclose(R.swing_height(s, p), [0.0, 0.0])


def test_the_runtime_builds_the_same_clock_as_the_env(tmp_path):
    env = _env(0.8, n=2)
    runner, _ = make_runner(env, PPOConfig(), tmp_path / "tb", lambda *a: None, "cpu")
    export_policy(runner, env, tmp_path / "exp", "lmo", 1)
    pol = ExportedPolicy(tmp_path / "exp")
    rt = PolicyRunner(pol, env.robot, 2)
    J = len(env.robot.actuated_joints)
    st = RobotState(
        np.zeros((2, 3)), np.tile([0.0, 0.0, -1.0], (2, 1)), np.tile(env.default, (2, 1)), np.zeros((2, J))
    )
    cmd = np.array([[1.0, 0.0, 0.0, env.h_nom], [0.0, 0.0, 0.0, env.h_nom]])
    targets = np.tile(env.default, (2, 1))
    for _ in range(10):
        rt.act(st, cmd, targets)
    f = rt.hist[:, 0]
    ang = 2 * math.pi * 10 * 0.02 / 0.8
    assert np.allclose(f[0, 4:6], [math.sin(ang), math.cos(ang)], atol=1e-6)
    assert np.all(f[1, 4:6] == 0.0)


def test_the_stepping_reference_lifts_the_swing_foot_with_a_level_sole():
    from wbvla_cli.lmo.runtime import GaitReference
    from wbvla_cli.robots import registry

    robot = registry.get("x2")
    ref = GaitReference.for_robot(robot, 0.6, 0.6)
    legs = list(robot.legs)
    mid_left_swing = np.array([0.8, 0.8])  # left leg halfway through its swing [0.6, 1.0)
    out = ref(mid_left_swing, np.array([True, False]))
    assert abs(out[0, legs.index("left_knee")] - 0.6) < 1e-12
    assert (
        abs(out[0, legs.index("left_hip_pitch")] + 0.3) < 1e-12
        and abs(out[0, legs.index("left_ankle_pitch")] + 0.3) < 1e-12
    )
    assert np.all(
        out[0, [i for i, n in enumerate(legs) if n.startswith("right")]] == 0.0
    )  # the right leg stands
    assert np.all(out[1] == 0.0)  # no flag, no stepping
    # half a stride later the right leg swings the same way
    out2 = ref(np.array([0.3]), np.array([True]))
    assert abs(out2[0, legs.index("right_knee")] - 0.6) < 1e-12 and out2[0, legs.index("left_knee")] == 0.0


def test_env_and_runtime_add_the_same_stepping_reference(tmp_path):
    env = LmoEnv(
        TrainLmoConfig(
            num_envs=2, threads=1, stage1={"gait_period_s": 0.8, "gait_reference_rad": 0.6}
        ).env_config(1)
    )
    runner, _ = make_runner(env, PPOConfig(), tmp_path / "tb", lambda *a: None, "cpu")
    export_policy(runner, env, tmp_path / "exp", "lmo", 1)
    rt = PolicyRunner(ExportedPolicy(tmp_path / "exp"), env.robot, 1)
    assert rt.gait_ref is not None
    rt.phase[:] = 0.8 - 0.02 / 0.8  # observe() advances it to mid left swing
    J = len(env.robot.actuated_joints)
    st = RobotState(np.zeros((1, 3)), np.array([[0.0, 0.0, -1.0]]), env.default[None], np.zeros((1, J)))
    targets = env.default[None].copy()
    rt.act(st, np.array([[1.0, 0.0, 0.0, env.h_nom]]), targets)
    legs = env.robot.group_slice("legs")
    residual = targets[0, legs] - env.default[legs] - rt.scale * rt.prev_action[0]
    expected = env.gait_ref(np.array([0.8]), np.array([True]))[0]
    assert np.allclose(residual, expected, atol=1e-9)


def _foot_poses(model, qpos):
    import mujoco

    d = mujoco.MjData(model)
    d.qpos[:] = qpos
    mujoco.mj_kinematics(model, d)
    out = []
    for side in ("left", "right"):
        b = model.body(f"{side}_foot").id
        R = d.xmat[b].reshape(3, 3)
        out.append((d.xpos[b].copy(), math.atan2(R[1, 0], R[0, 0]), R[2, 2]))
    return out


def test_the_sweep_carries_each_foot_along_the_command_with_a_level_sole():
    from wbvla_cli.lmo.runtime import GaitReference
    from wbvla_cli.robots import registry
    from wbvla_cli.sim.batched import BatchedSim
    from wbvla_cli.sim.scene import build_scene

    robot = registry.get("x2")
    scene = build_scene(robot)
    m = scene.model
    q0 = BatchedSim(scene, 1, threads=1).standing_qpos()
    adr = np.array([m.jnt_qposadr[m.joint(j).id] for j in robot.legs])
    ref = GaitReference.for_robot(robot, 0.6, 0.6, (0.12, 0.12, 0.075))
    rest = _foot_poses(m, q0)

    def feet(phase, direction):
        q = q0.copy()
        q[adr] += ref(np.array([phase]), np.array([True]), np.array([direction], float))[0]
        return _foot_poses(m, q)

    # phase 0: the left foot touches down (ahead), the right one is 40% into its stance
    for axis, direction in enumerate(([1, 0, 0], [0, 1, 0], [0, 0, 1])):
        for sign in (1.0, -1.0):
            d = sign * np.array(direction, float)
            (pl, yl, ul), (pr, yr, ur) = feet(0.0, d)
            (pl2, yl2, _), _ = feet(0.6, d)  # the left foot lifts off, behind
            if axis < 2:
                assert sign * (pl[axis] - rest[0][0][axis]) > 0.06  # about 0.072 m ahead along the command
                assert sign * (pl2[axis] - rest[0][0][axis]) < -0.06
            else:
                assert sign * (yl - rest[0][1]) > 0.06 and sign * (yl2 - rest[0][1]) < -0.06
            assert ul > 0.999 and ur > 0.999  # soles level within 2.6 degrees
    # still, or no direction: the lift only
    lift = ref(np.array([0.8]), np.array([True]))
    assert np.allclose(ref(np.array([0.8]), np.array([True]), np.zeros((1, 3))), lift)
    assert np.all(ref(np.array([0.8]), np.array([False]), np.ones((1, 3))) == 0.0)


def test_the_sweep_is_mirror_symmetric():
    from wbvla_cli.lmo.runtime import GaitReference
    from wbvla_cli.lmo.symmetry import joint_mirror
    from wbvla_cli.robots import registry
    from wbvla_cli.sim.scene import build_scene

    robot = registry.get("x2")
    perm, sign = joint_mirror(build_scene(robot).model, robot.legs)
    ref = GaitReference.for_robot(robot, 0.6, 0.6, (0.12, 0.12, 0.075))
    rng = np.random.default_rng(0)
    phase = rng.uniform(0, 1, 64)
    d = rng.uniform(-1, 1, (64, 3))
    out = ref(phase, np.ones(64, bool), d)
    mirrored = ref((phase + 0.5) % 1.0, np.ones(64, bool), d * [1.0, -1.0, -1.0])
    assert np.allclose(mirrored, out[:, perm] * sign, atol=1e-12)


def test_env_and_runtime_add_the_same_sweep_in_both_command_modes(tmp_path):
    for mode, controller in (("discrete", "lmo"), ("velocity", "velocity")):
        stage = {"gait_period_s": 0.8, "gait_reference_rad": 0.6, "gait_sweep_rad": [0.12, 0.12, 0.075]}
        env = LmoEnv(TrainLmoConfig(controller=controller, num_envs=2, threads=1, stage1=stage).env_config(1))
        runner, _ = make_runner(env, PPOConfig(), tmp_path / f"tb-{mode}", lambda *a: None, "cpu")
        export_policy(runner, env, tmp_path / f"exp-{mode}", controller, 1)
        rt = PolicyRunner(ExportedPolicy(tmp_path / f"exp-{mode}"), env.robot, 1)
        rt.phase[:] = 0.1 - 0.02 / 0.8
        env.commands.flags[:] = [1.0, -1.0, 0.0]
        env.commands.v_goal[:] = [0.3, 0.15, 0.0]
        u = env.commands.observation[:1]
        J = len(env.robot.actuated_joints)
        st = RobotState(np.zeros((1, 3)), np.array([[0.0, 0.0, -1.0]]), env.default[None], np.zeros((1, J)))
        targets = env.default[None].copy()
        rt.act(st, u, targets)
        legs = env.robot.group_slice("legs")
        residual = targets[0, legs] - env.default[legs] - rt.scale * rt.prev_action[0]
        direction = env.gait_ref.direction(u, mode, np.asarray(env.cfg.commands.cruise))
        assert np.allclose(direction, [[1.0, -1.0, 0.0]] if mode == "discrete" else [[1.0, -0.5, 0.0]])
        expected = env.gait_ref(np.array([0.1]), np.array([True]), direction)[0]
        assert np.allclose(residual, expected, atol=1e-9)
        assert np.abs(expected).max() > 0.05


def test_a_sweep_needs_the_lift_and_sane_amplitudes():
    import pytest

    from wbvla_cli.errors import ConfigError

    for bad in ({"gait_period_s": 0.8, "gait_sweep_rad": [0.1, 0.1, 0.1]},
                {"gait_period_s": 0.8, "gait_reference_rad": 0.6, "gait_sweep_rad": [0.1, 0.9, 0.1]}):  # fmt: skip
        with pytest.raises(ConfigError, match="gait_sweep_rad"):
            TrainLmoConfig(num_envs=2, threads=1, stage1=bad).env_config(1).validate()
