from pathlib import Path

import numpy as np
import pytest
import torch
from tensordict import TensorDict

from wbvla_cli.errors import ConfigError, RunError
from wbvla_cli.lmo.config import TrainLmoConfig
from wbvla_cli.lmo.env import LmoEnv
from wbvla_cli.lmo.rewards import TERMS
from wbvla_cli.lmo.symmetry import augment
from wbvla_cli.robots import registry
from wbvla_cli.sim.batched import BatchedSim
from wbvla_cli.sim.scene import SceneSpec, build_scene


def make_env(stage=1, n=8, **over):
    cfg = TrainLmoConfig(num_envs=n, threads=1, stages=(1, 2), **{f"stage{stage}": over}).env_config(stage)
    return LmoEnv(cfg)


def test_vecenv_contract_shapes_and_logs():
    env = make_env()
    obs = env.get_observations()
    n, L = env.num_envs, env.num_actions
    assert L == 12 and set(obs.keys()) == {"policy", "privileged"}
    assert obs["policy"].shape == (n, env.frame_dim * env.cfg.history)
    assert obs["policy"].dtype == torch.float32
    obs, rew, done, extras = env.step(torch.zeros(n, L))
    assert rew.shape == (n,) and done.shape == (n,) and done.dtype == torch.bool
    assert extras["time_outs"].shape == (n,)
    assert isinstance(env.episode_length_buf, torch.Tensor) and int(env.episode_length_buf.max()) == 1
    assert env.max_episode_length == 1000
    log = extras["log"]
    assert all(k.count("/") == 1 for k in log)
    assert "Metrics/nan_resets" in log and "Metrics/alive_s" in log
    # per-term episode sums are logged for every weighted term when episodes end
    env2 = make_env(episode_s=0.1)
    for _ in range(5):
        _, _, d, ex = env2.step(torch.zeros(env2.num_envs, L))
        if d.any():
            break
    assert d.all() and ex["time_outs"].all()  # time limit, not falls
    assert {k.split("/")[1] for k in ex["log"] if k.startswith("Episode_Reward/")} == set(env2.weights)
    assert set(env2.weights) <= set(TERMS)
    assert int(env2.episode_length_buf.max()) == 0  # auto-reset


def test_nan_actions_reset_the_env_and_are_counted():
    env = make_env()
    a = torch.zeros(env.num_envs, env.num_actions)
    a[2, 0] = float("nan")
    obs, rew, done, extras = env.step(a)
    assert bool(done[2]) and not bool(extras["time_outs"][2])
    assert extras["log"]["Metrics/nan_resets"] == 1.0
    assert torch.isfinite(obs["policy"]).all() and torch.isfinite(rew).all()
    obs, rew, done, _ = env.step(torch.zeros(env.num_envs, env.num_actions))
    assert torch.isfinite(obs["policy"]).all()


def test_standing_without_randomisation_survives_and_discrete_commands_are_observed():
    env = make_env(n=4, dr={"enabled": False}, arms={"mode": "default"})
    falls = 0
    for _ in range(100):
        obs, _, done, ex = env.step(torch.zeros(4, env.num_actions))
        falls += int(done.sum())
    assert falls == 0
    u = obs["policy"][:, :4].numpy()
    assert set(np.unique(u[:, :3])) <= {-1.0, 0.0, 1.0}
    np.testing.assert_allclose(u[:, 3], env.commands.h_star, atol=1e-6)


def test_randomisation_differs_per_env_and_pushes_move_the_base():
    env = make_env(n=16, dr={"push_interval_s": 0.02, "push_velocity_mps": 0.5, "curriculum_start": 1.0})
    p = env.randomizer.params
    assert np.ptp(p["friction"]) > 0.1 and np.ptp(p["torso_payload"]) > 1.0
    assert (p["friction"] >= 0.1).all() and (p["friction"] <= 3.0).all()
    assert set(np.unique(env.action_lag)) <= set(range(2, 9))
    assert (env.imu_delay.lag >= 1).all() and (env.imu_delay.lag <= 10).all()
    v0 = env.sim.base_lin_vel_world[:, :2].copy()
    env.step(torch.zeros(16, env.num_actions))
    dv = np.linalg.norm(env.sim.base_lin_vel_world[:, :2] - v0, axis=1)
    assert dv.max() > 0.05


def test_randomisation_curriculum_scales_ranges_and_rises_when_envs_survive():
    from wbvla_cli.lmo.config import LmoRandomization

    full = LmoRandomization()
    zero = full.at_level(0.0)
    assert (
        zero.friction == (1.0, 1.0)
        and zero.torso_payload_kg == (0.0, 0.0)
        and zero.action_lag_steps == (0, 0)
    )
    half = full.at_level(0.5)
    assert half.friction == pytest.approx((0.55, 2.0)) and half.push_velocity_mps == pytest.approx(0.25)
    assert full.at_level(1.0) == full
    env = make_env(n=4, dr={"curriculum_step": 0.25}, arms={"curriculum_start": 0.0, "curriculum_step": 0.5},
                   episode_s=2.0)  # fmt: skip
    assert env.dr_level == 0.0
    for _ in range(100):  # 2 s without falls (nominal dynamics, zero actions): one curriculum step
        env.step(torch.zeros(4, env.num_actions))
    assert env.dr_level == pytest.approx(0.25) and env.arm_gen.factor == pytest.approx(0.5)
    assert env.curriculum_state() == {"dr_level": 0.25, "push_level": 1.0, "arm_range": 0.5}


def test_mirror_is_an_involution_and_fixes_the_default_pose():
    env = make_env()
    assert env.mirror is not None
    obs = env.get_observations()
    acts = torch.randn(env.num_envs, env.num_actions)
    aug_obs, aug_act = augment(env, obs, acts)
    n = env.num_envs
    assert aug_obs["policy"].shape[0] == 2 * n and aug_act.shape[0] == 2 * n
    back_obs, back_act = augment(env, aug_obs[n:], aug_act[n:])
    torch.testing.assert_close(back_obs["policy"][n:], obs["policy"], rtol=0, atol=0)
    torch.testing.assert_close(back_obs["privileged"][n:], obs["privileged"], rtol=0, atol=0)
    torch.testing.assert_close(back_act[n:], acts, rtol=0, atol=0)
    # the default pose is mirror-symmetric: q - q_default of the default is 0 and stays 0
    m = env.mirror
    Jo = len(env.obs_joints)
    d = env.default[env.obs_joints]
    jp = m.policy_perm[10 : 10 + Jo] - 10
    np.testing.assert_allclose(d[jp] * m.policy_sign[10 : 10 + Jo], d, atol=1e-12)
    # left hip roll (index 1) mirrors to minus the right hip roll (index 7)
    assert m.action_perm[1] == 7 and m.action_sign[1] == -1.0
    assert m.action_perm[0] == 6 and m.action_sign[0] == 1.0


def test_stage2_replays_clips_on_the_arms():
    env = make_env(stage=2, n=4)
    q0 = env.sim.joint_pos[:, env.arms].copy()
    for _ in range(25):
        env.step(torch.zeros(4, env.num_actions))
    moved = np.abs(env.sim.joint_pos[:, env.arms] - q0).max()
    assert moved > 0.05
    assert env.weights["direction"] < 0


def test_velocity_controller_observes_continuous_commands():
    cfg = TrainLmoConfig(controller="velocity", num_envs=64, threads=1).env_config(1)
    env = LmoEnv(cfg)
    env.commands.resample(np.arange(64))
    u = env.commands.observation
    assert len(np.unique(np.round(u[:, 0], 6))) > 10
    assert "stand_still" not in env.weights and "direction" not in env.weights


@pytest.mark.parametrize("lag", [0, 1, 3, 4, 6, 8])
def test_native_action_lag_delays_targets_by_whole_physics_steps(lag):
    scene = build_scene(registry.get("x2"), SceneSpec(action_history=10))
    a = BatchedSim(scene, 2, decimation=4)
    a.set_action_lag(np.array([0, lag]))
    b = BatchedSim(build_scene(registry.get("x2")), 1, decimation=1)  # reference: no history, per substep
    t0 = a.default_targets.copy()
    t1 = t0.copy()
    t1[0] += 0.2  # a step in the first leg joint's target, issued at physics step 8
    for t in (t0, t0, t1, t1, t1):
        a.step(np.tile(t, (2, 1)))
    seq = [t0] * (8 + lag) + [t1] * (12 - lag)
    for t in seq:
        b.step(t[None])
    np.testing.assert_allclose(a.qpos[1], b.qpos[0], atol=1e-10)
    if lag:
        assert np.abs(a.qpos[1] - a.qpos[0]).max() > 1e-6  # the lag changed the motion
    with pytest.raises(ValueError):
        a.set_action_lag(np.array([0, 9]))


@pytest.mark.parametrize("robot", ["x2", "g1"])
def test_env_builds_for_builtin_robots(robot):
    from wbvla_cli.robots import g1

    if robot == "g1" and not g1.available():
        pytest.skip("needs the wbvla[g1] extra")
    env = make_env(n=2, robot=robot)
    obs, rew, done, _ = env.step(torch.zeros(2, env.num_actions))
    assert torch.isfinite(rew).all() and obs["policy"].shape[1] == env.frame_dim * env.cfg.history


def test_example_config_builds_both_stages():

    from wbvla_cli.config import build, load_file

    cfg = build(TrainLmoConfig, load_file(_EXAMPLES / "train_lmo.yaml"))
    assert cfg.stages == (1, 2) and cfg.stage_iterations(2) == 100
    s1, s2 = cfg.env_config(1), cfg.env_config(2)
    assert s1.dr.curriculum_start == 0.0 and s1.commands.goal == "uniform" and s1.arms.mode == "random"
    assert s2.dr.curriculum_start == 1.0 and s2.commands.goal == "fixed" and s2.arms.mode == "clips"
    assert s2.weights()["direction"] == -1.0 and s1.weights()["direction"] == 0.0


_EXAMPLES = Path(__file__).resolve().parents[2] / "examples"
# every leg of the reference controllers' record (examples/train_lmo_reference*.yaml), so a new leg is covered
_LEGS = sorted(p.stem.removeprefix("train_lmo_") for p in _EXAMPLES.glob("train_lmo_reference*.yaml"))


def test_the_reference_legs_are_found():
    expected = {"reference", "reference_settle", "reference_station_pull", "reference_station_squat"}
    assert expected <= set(_LEGS)


@pytest.mark.parametrize("leg", _LEGS)
def test_reference_leg_configs_validate(leg):
    """Each leg of the reference controllers' record is a config that still builds and validates."""
    from wbvla_cli.config import build, load_file

    d = load_file(_EXAMPLES / f"train_lmo_{leg}.yaml")
    if d.get("stages") == [2]:  # a Stage II leg continues an earlier one (--init, as its header says)
        d["init"] = "reference/train-lmo/x2-lmo"
    cfg = build(TrainLmoConfig, d)
    for stage in cfg.stages:
        env_cfg = cfg.env_config(stage)
        env_cfg.validate()
    if leg == "reference_settle":
        w = env_cfg.weights()
        assert w["track_position"] == 1.0 and w["track_heading"] == 1.0
        assert env_cfg.commands.axis_weights == (0.3, 0.35, 0.35)


def test_user_spec_robot_without_arms(tmp_path):
    from tests.robots.test_robots import _user_spec

    spec = str(_user_spec(tmp_path))
    for stage in (1, 2):
        env = make_env(stage=stage, n=2, robot=spec)
        assert env.arm_gen is None and env.num_actions == 12
        obs, rew, done, _ = env.step(torch.zeros(2, 12))
        assert torch.isfinite(rew).all()
        assert obs["policy"].shape[1] == env.frame_dim * env.cfg.history


def test_runtime_builds_the_same_observation_as_the_training_env(tmp_path):
    """The robot-side runner and the env agree on the observation layout (no lags, no noise)."""
    from wbvla_cli.lmo.config import PPOConfig
    from wbvla_cli.lmo.export import ExportedPolicy, export_policy
    from wbvla_cli.lmo.runtime import PolicyRunner, RobotState
    from wbvla_cli.lmo.train import make_runner

    env = make_env(n=3, dr={"enabled": False})
    runner, _ = make_runner(env, PPOConfig(), tmp_path / "tb", lambda *a: None, "cpu")
    export_policy(runner, env, tmp_path / "exp", "lmo", 1)
    pol = ExportedPolicy(tmp_path / "exp")
    rt = PolicyRunner(pol, env.robot, 3)
    acts = [torch.randn(3, 12) * 0.2 for _ in range(4)]
    # replay the env's actions through the runtime's bookkeeping and compare after each step
    obs = env.get_observations()
    rt_obs = rt.observe(RobotState.from_sim(env.sim), env.commands.observation)
    np.testing.assert_allclose(rt_obs, obs["policy"].numpy(), atol=1e-6)
    for a in acts:
        obs, _, done, _ = env.step(a)
        assert not done.any()
        rt.prev_action[:] = a.numpy()
        rt_obs = rt.observe(RobotState.from_sim(env.sim), env.commands.observation)
        np.testing.assert_allclose(rt_obs, obs["policy"].numpy(), atol=1e-5)


def test_nan_in_the_simulation_resets_that_env_only():
    env = make_env(n=4)
    env.sim.qvel[1, 3] = float("nan")  # a diverged simulation state
    obs, rew, done, extras = env.step(torch.zeros(4, env.num_actions))
    assert done.tolist() == [False, True, False, False]
    assert extras["log"]["Metrics/nan_resets"] == 1.0
    assert (
        torch.isfinite(obs["policy"]).all()
        and torch.isfinite(obs["privileged"]).all()
        and torch.isfinite(rew).all()
    )
    assert np.isfinite(env.sim.qvel).all()


def test_wrench_pushes_are_held_for_their_duration_within_the_protocol_bounds_and_follow_the_push_level():
    """The CoM-sway protocol's disturbance in training: a torso force up to 150 N and a yaw torque up to 30 N m
    held for 0.2 s (10 control steps), then cleared; at push level 0 nothing is applied."""
    dr = {"push_velocity_mps": 0.0, "push_force_n": 150.0, "push_torque_nm": 30.0, "push_duration_s": 0.2,
          "push_interval_s": 1.0, "curriculum_start": 0.0}  # fmt: skip
    env = make_env(n=16, arms={"mode": "default"}, dr=dr)
    env.push_phase[:] = 0  # every env pushed at the same step
    torso = env.scene.torso_id
    seen = []
    for _ in range(60):
        env.step(torch.zeros(16, env.num_actions))
        seen.append(env.sim._xfrc[:, torso].copy())
    w = np.stack(seen)  # (steps, envs, 6)
    on = np.abs(w).sum(axis=2) > 0
    assert on.any(axis=0).sum() >= 12  # (uniform magnitudes: an env may draw almost nothing)
    for e in np.flatnonzero(on.any(axis=0)):
        runs = np.diff(np.r_[0, on[:, e].astype(int), 0])
        assert set((np.flatnonzero(runs == -1) - np.flatnonzero(runs == 1)).tolist()) == {10}
    assert np.hypot(w[..., 0], w[..., 1]).max() <= 150.0 + 1e-9 and np.abs(w[..., 2]).max() == 0.0
    assert np.abs(w[..., 5]).max() <= 30.0 and np.abs(w[..., 3:5]).max() == 0.0
    assert np.abs(w[..., 5]).max() > 5.0  # yaw torques, not only forces
    calm = make_env(n=4, arms={"mode": "default"}, dr={**dr, "push_curriculum_start": 0.0})
    calm.push_phase[:] = 0
    for _ in range(55):
        calm.step(torch.zeros(4, calm.num_actions))
        assert np.abs(calm.sim._xfrc[:, torso]).max() == 0.0
    assert calm.curriculum_state()["push_level"] == 0.0


def test_recovery_latch_triggers_on_tilt_or_rate_and_holds():
    from wbvla_cli.lmo.runtime import RecoveryLatch

    latch = RecoveryLatch(3, tilt=0.1, rate=1.0, hold_steps=3)
    g = np.array([[0.0, 0.0, -1.0], [0.2, 0.0, -0.98], [0.0, 0.0, -1.0]])
    w = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 1.5]])
    assert latch.update(g, w).tolist() == [False, True, True]
    calm_g, calm_w = np.tile([0.0, 0.0, -1.0], (3, 1)), np.zeros((3, 3))
    assert [latch.update(calm_g, calm_w).tolist() for _ in range(3)] == [[False, True, True]] * 2 + [
        [False] * 3
    ]
    assert not RecoveryLatch(3, 0.0, 0.0, 3).update(g, w).any()


def test_recovery_latch_with_a_baseline_ignores_a_held_lean_and_still_catches_a_push():
    """From a baseline (the gravity averaged over ``baseline_steps``) the latch does not trip on the lean a
    posture builds slowly (a squat reaching down) that trips the latch measured from upright, and trips on a
    quick tilt of the same size from there; a reset starts the baseline from the new posture."""
    from wbvla_cli.lmo.runtime import RecoveryLatch

    def g_of(tilt):  # a forward lean of |g_xy| = tilt
        return np.tile([tilt, 0.0, -float(np.sqrt(1 - tilt**2))], (2, 1))

    upright = RecoveryLatch(2, tilt=0.2, rate=0.0, hold_steps=3)
    based = RecoveryLatch(2, tilt=0.2, rate=0.0, hold_steps=3, baseline_steps=100)
    w = np.zeros((2, 3))
    hits_upright = hits_based = 0
    for k in range(250):  # a lean growing to 0.3 over 5 s at 50 Hz, then held
        g = g_of(min(0.3, 0.3 * k / 250))
        hits_upright += int(upright.update(g, w).any())
        hits_based += int(based.update(g, w).any())
    for _ in range(300):
        hits_upright += int(upright.update(g_of(0.3), w).any())
        hits_based += int(based.update(g_of(0.3), w).any())
    assert hits_upright > 100 and hits_based == 0
    assert np.allclose(based.gravity[:, 0], 0.0, atol=0.02)  # the held lean is the baseline now
    push = np.tile([0.3 - 0.25, 0.0, -float(np.sqrt(1 - 0.05**2))], (2, 1))  # tipped back by 0.25 at once
    assert based.update(push, w).all()
    assert based.gravity[0, 0] == pytest.approx(-0.25, abs=0.02)  # capture steps toward the tilt from there
    based.reset(np.array([1]))
    out = based.update(g_of(0.3), w)
    assert out.tolist() == [
        True,
        False,
    ]  # env 1 starts again from the posture it is in; env 0 holds the latch


def test_recovery_latch_by_posture_measures_from_the_baseline_only_in_a_squat():
    """``posture`` "squat": the same held lean trips the latch where the commanded height is nominal (a push
    standing is caught from upright) and not where it is a squat."""
    from wbvla_cli.errors import ConfigError
    from wbvla_cli.lmo.runtime import SQUAT_MARGIN_M, RecoveryLatch

    latch = RecoveryLatch(2, tilt=0.2, rate=0.0, hold_steps=3, baseline_steps=100, posture="squat",
                          nominal_height=0.74)  # fmt: skip
    h = np.array([0.74, 0.74 - 2 * SQUAT_MARGIN_M])  # standing, squatting
    w = np.zeros((2, 3))
    hits = np.zeros(2, dtype=int)
    for k in range(400):
        lean = min(0.3, 0.3 * k / 250)
        hits += latch.update(np.tile([lean, 0.0, -float(np.sqrt(1 - lean**2))], (2, 1)), w, h)
    assert hits[0] > 100 and hits[1] == 0
    # the baseline followed while the latch was off: standing until the lean tripped it, squatting throughout
    assert latch.base[0, 0] < 0.2 and latch.base[1, 0] == pytest.approx(0.3, abs=0.03)
    with pytest.raises(ValueError, match="commanded heights"):
        latch.update(np.zeros((2, 3)), w)
    with pytest.raises(ConfigError, match="posture"):
        RecoveryLatch(2, 0.2, 0.0, 3, baseline_steps=100, posture="crouch")


def test_recovery_latch_with_a_release_tilt_holds_while_the_robot_still_leans():
    """Hysteresis: a latch tripped at 0.2 stays on while the tilt is above ``release`` (0.1), after the hold has
    run out; without it the latch lets go ``hold_steps`` after the tilt fell under 0.2; both let go upright."""
    from wbvla_cli.errors import ConfigError
    from wbvla_cli.lmo.runtime import RecoveryLatch

    def g_of(tilt):
        return np.array([[0.0, tilt, -float(np.sqrt(1 - tilt**2))]])

    plain = RecoveryLatch(1, tilt=0.2, rate=0.0, hold_steps=3)
    held = RecoveryLatch(1, tilt=0.2, rate=0.0, hold_steps=3, release=0.1)
    w = np.zeros((1, 3))
    assert plain.update(g_of(0.25), w).all() and held.update(g_of(0.25), w).all()
    for _ in range(10):  # leaning 0.15: under the threshold, over the release
        a, b = plain.update(g_of(0.15), w), held.update(g_of(0.15), w)
    assert not a.any() and b.all()
    for _ in range(3):
        b = held.update(g_of(0.05), w)
    assert not b.any()  # back under the release: the hold runs out as before
    assert not RecoveryLatch(1, 0.2, 0.0, 3, release=0.1).update(g_of(0.15), w).any()  # it takes a trip first
    with pytest.raises(ConfigError, match="release"):
        RecoveryLatch(1, 0.2, 0.0, 3, release=0.3)


def test_station_keeping_walks_a_zero_command_back_to_its_anchor_with_hysteresis():
    """The keeper turns a zero command into flags toward where the command went to zero, per axis in the base
    frame, from ``start`` until back within ``stop``; any other command passes unchanged and re-anchors when it
    drops; a velocity controller gets its cruise speeds."""
    from wbvla_cli.errors import ConfigError
    from wbvla_cli.lmo.runtime import StationKeeper

    sk = StationKeeper(2, start=(0.2, 0.2), stop=(0.05, 0.05), mode="discrete", cruise=(0.3, 0.3, 0.3))
    zero = np.array([[0.0, 0.0, 0.0, 0.7]] * 2)
    assert np.array_equal(sk.update(zero, np.zeros((2, 3))), zero)  # anchored where it starts
    # env 0 pushed 0.25 m back; env 1 pushed 0.25 m along world -x and turned to face world +y (90 deg left):
    # its anchor lies to its right and it must turn right
    pushed = np.array([[-0.25, 0.0, 0.0], [-0.25, 0.0, np.pi / 2]])
    assert np.allclose(sk.update(zero, pushed), [[1, 0, 0, 0.7], [0, -1, -1, 0.7]])
    near = np.array([[-0.1, 0.0, 0.0], [0.0, 0.1, 0.1]])  # inside start, outside stop: still walking back
    assert np.allclose(sk.update(zero, near), [[1, 0, 0, 0.7], [0, -1, -1, 0.7]])
    home = np.array([[-0.03, 0.01, 0.0], [-0.02, 0.0, 0.02]])
    assert np.array_equal(sk.update(zero, home), zero)
    assert np.array_equal(sk.update(zero, near), zero)  # stopped: 0.1 m is not enough to start again
    walk = np.array([[-1.0, 0.0, 0.0, 0.7]] * 2)  # a command is obeyed as given, however far from the anchor
    assert np.array_equal(sk.update(walk, pushed + [[-0.5, 0, 0]]), walk)
    assert np.array_equal(
        sk.update(zero, pushed + [[-0.5, 0, 0]]), zero
    )  # dropped: the new spot is the anchor
    vel = StationKeeper(1, (0.2, 0.2), (0.05, 0.05), mode="velocity", cruise=(0.3, 0.25, 0.4))
    vel.update(zero[:1], np.zeros((1, 3)))
    assert np.allclose(vel.update(zero[:1], np.array([[0.3, 0.0, -0.3]])), [[-0.3, 0.0, 0.4, 0.7]])
    with pytest.raises(ConfigError, match="station keeping: stop"):
        StationKeeper(1, (0.2, 0.2), (0.2, 0.05), "discrete", (0.3, 0.3, 0.3))


def test_station_keeping_settles_gives_up_and_anchors_where_the_robot_was_calm_or_lags():
    """``settle_steps``: the coast after a command drops is not a displacement (the anchor follows it);
    ``give_up_steps``: a walk back that has not arrived by then ends where the robot is; anchor "calm": the
    anchor follows a standing robot unless the recovery latch is on, so only what a push did is undone; anchor
    "lag": it follows a standing robot ``follow_steps`` behind, so a slow drift is let be and a push is not."""
    from wbvla_cli.errors import ConfigError
    from wbvla_cli.lmo.runtime import StationKeeper

    def at(x):
        return np.array([[x, 0.0, 0.0]])

    walk, zero = np.array([[1.0, 0.0, 0.0, 0.7]]), np.array([[0.0, 0.0, 0.0, 0.7]])
    plain = StationKeeper(1, (0.2, 0.2), (0.05, 0.05), "discrete", (0.3, 0.3, 0.3))
    settled = StationKeeper(1, (0.2, 0.2), (0.05, 0.05), "discrete", (0.3, 0.3, 0.3), settle_steps=3,
                            give_up_steps=2)  # fmt: skip
    out = {id(k): [] for k in (plain, settled)}
    for cmd, x in [(walk, 0.0), (zero, 0.0), (zero, 0.1), (zero, 0.2), (zero, 0.3), (zero, 0.5), (zero, 0.5),
                   (zero, 0.5)]:  # fmt: skip
        for k in (plain, settled):
            out[id(k)].append(k.update(cmd, at(x))[0, 0])
    assert out[id(plain)][2:] == [0.0, 0.0, -1.0, -1.0, -1.0, -1.0]  # the coast itself walked back
    assert np.isclose(settled.anchor[0, 0], 0.5)  # anchored at 0.2 after the settling, then given up
    assert out[id(settled)][2:] == [0.0, 0.0, 0.0, -1.0, -1.0, 0.0]
    calm = StationKeeper(1, (0.2, 0.2), (0.05, 0.05), "discrete", (0.3, 0.3, 0.3), anchor="calm")
    no, yes = np.array([False]), np.array([True])
    assert calm.update(zero, at(0.0), no)[0, 0] == 0.0
    assert calm.update(zero, at(0.3), no)[0, 0] == 0.0  # a slow drift while undisturbed is followed
    assert calm.update(zero, at(0.6), yes)[0, 0] == -1.0  # pushed 0.3 m while the latch is on: back
    assert calm.update(zero, at(0.45), no)[0, 0] == -1.0  # the latch released: still on the way back
    assert calm.update(zero, at(0.32), no)[0, 0] == 0.0
    lag = StationKeeper(
        1, (0.2, 0.2), (0.05, 0.05), "discrete", (0.3, 0.3, 0.3), anchor="lag", follow_steps=10
    )
    drift = [lag.update(zero, at(0.01 * k))[0, 0] for k in range(100)]  # a drift of 1 cm a step
    assert drift == [0.0] * 100 and 0.08 < 0.99 - lag.anchor[0, 0] < 0.12  # followed, 10 steps behind
    assert lag.update(zero, at(1.4))[0, 0] == -1.0  # a push outruns it: walked back
    assert lag.update(zero, at(1.3))[0, 0] == -1.0 and np.isclose(lag.anchor[0, 0], 0.9, atol=0.05)
    with pytest.raises(ConfigError, match="anchor 'spot'"):
        StationKeeper(1, (0.2, 0.2), (0.05, 0.05), "discrete", (0.3, 0.3, 0.3), anchor="spot")


def test_course_keeping_holds_the_heading_the_line_and_the_spot_the_command_leaves_at_zero():
    """While a command moves the robot, the keeper anchors where the command changed and steers the axes the
    command leaves at zero back with the controller's own flags (hysteresis per axis, in the base frame): the
    heading of a straight walk and its line, the spot of a turn alone (``spot``), nothing of an arc; the
    commanded axes pass unchanged and a zero command is not touched; ``engage_steps``: only a command held
    that long is steered."""
    from wbvla_cli.errors import ConfigError
    from wbvla_cli.lmo.runtime import CourseKeeper

    def cmd(x, y, psi):
        return np.array([[x, y, psi, 0.7]])

    def odo(x, y, yaw):
        return np.array([[x, y, yaw]])

    ck = CourseKeeper(1, start=(0.1, 0.1), stop=(0.03, 0.03), mode="discrete", cruise=(0.3, 0.3, 0.3))
    fwd = cmd(1, 0, 0)
    assert np.array_equal(ck.update(fwd, odo(2.0, 1.0, np.pi / 2)), fwd)  # anchored facing world +y at (2, 1)
    # 0.5 m along the walk, 0.15 m to its right (world +x) and turned 0.15 rad right: steer left, turn left
    assert np.allclose(ck.update(fwd, odo(2.15, 1.5, np.pi / 2 - 0.15)), [[1, 1, 1, 0.7]])
    assert np.allclose(ck.update(fwd, odo(2.05, 1.6, np.pi / 2 - 0.05)), [[1, 1, 1, 0.7]])  # inside start
    assert np.allclose(ck.update(fwd, odo(2.02, 1.7, np.pi / 2 - 0.01)), fwd)  # within stop: released
    assert np.allclose(ck.update(fwd, odo(2.07, 1.8, np.pi / 2 - 0.07)), fwd)  # not enough to start again
    back = cmd(-1, 0, 0)  # a new command re-anchors: the same pose is no error
    assert np.array_equal(ck.update(back, odo(2.07, 1.8, np.pi / 2 - 0.07)), back)
    assert np.allclose(ck.update(back, odo(1.9, 1.6, np.pi / 2)), [[-1, -1, 0, 0.7]])  # 0.17 m left: right
    turn = cmd(0, 0, -1)
    ck.update(turn, odo(0.0, 0.0, 0.0))
    # facing world -y, 0.2 m along world +x (its left) from the spot: step right, keep turning
    assert np.allclose(ck.update(turn, odo(0.2, 0.0, -np.pi / 2)), [[0, -1, -1, 0.7]])
    nospot = CourseKeeper(1, (0.1, 0.1), (0.03, 0.03), "discrete", (0.3, 0.3, 0.3), spot=False)
    nospot.update(turn, odo(0.0, 0.0, 0.0))
    assert np.array_equal(nospot.update(turn, odo(0.2, 0.0, -np.pi / 2)), turn)
    arc = cmd(1, 0, 1)
    ck.update(arc, odo(0.0, 0.0, 0.0))
    assert np.array_equal(ck.update(arc, odo(0.5, 0.5, 1.0)), arc)
    zero = cmd(0, 0, 0)
    assert np.array_equal(ck.update(zero, odo(0.0, 0.0, 0.0)), zero)
    assert np.array_equal(ck.update(zero, odo(1.0, 1.0, 1.0)), zero)
    line = CourseKeeper(1, (0.1, 0.0), (0.03, 0.03), "velocity", (0.3, 0.25, 0.4))  # heading not kept
    walk = np.array([[0.0, 0.2, 0.0, 0.7]])
    line.update(walk, odo(0.0, 0.0, 0.0))
    assert np.allclose(line.update(walk, odo(0.2, 0.5, 0.3)), [[-0.3, 0.2, 0.0, 0.7]])
    late = CourseKeeper(1, (0.0, 0.1), (0.03, 0.03), "discrete", (0.3, 0.3, 0.3), engage_steps=3)
    steps = [late.update(fwd, odo(0.1 * k, 0.0, -0.2))[0, 2] for k in range(5)]
    assert steps == [0.0, 0.0, 0.0, 0.0, 0.0]  # anchored turned: no error
    late.update(cmd(0, 1, 0), odo(0.0, 0.0, 0.0))  # a side step anchors anew
    steps = [late.update(cmd(0, 1, 0), odo(0.0, 0.1 * k, -0.2))[0, 2] for k in range(1, 5)]
    assert steps == [0.0, 0.0, 1.0, 1.0]  # steered once the command has been held 3 steps
    with pytest.raises(ConfigError, match="course keeping: stop"):
        CourseKeeper(1, (0.1, 0.1), (0.1, 0.03), "discrete", (0.3, 0.3, 0.3))
    with pytest.raises(ConfigError, match="one start above 0"):
        CourseKeeper(1, (0.0, 0.0), (0.03, 0.03), "discrete", (0.3, 0.3, 0.3))


def test_station_keeping_comes_from_the_sidecar_and_needs_odometry(tmp_path):
    """A sidecar's ``command_space.station_keeping`` makes the runtime observe the keeper's command where the
    state carries odometry; without odometry (a driver without an estimator) the command is the one given."""
    import json
    import shutil

    from wbvla_cli import reference_controllers
    from wbvla_cli.errors import ConfigError
    from wbvla_cli.lmo.export import ExportedPolicy
    from wbvla_cli.lmo.runtime import PolicyRunner, RobotState

    src = reference_controllers.path("x2-lmo")
    for name in ("sk", "plain"):
        shutil.copytree(src, tmp_path / name)
    side = tmp_path / "sk" / "policy.json"
    meta = json.loads(side.read_text())
    meta["command_space"].pop("station_keeping", None)
    (tmp_path / "plain" / "policy.json").write_text(json.dumps(meta))
    meta["command_space"]["station_keeping"] = {
        "start_m": 0.2,
        "stop_m": 0.05,
        "start_rad": 0.2,
        "stop_rad": 0.05,
    }
    side.write_text(json.dumps(meta))
    robot = registry.get("x2")
    plain = PolicyRunner(ExportedPolicy(tmp_path / "plain"), robot, 1)
    kept = PolicyRunner(ExportedPolicy(tmp_path / "sk"), robot, 1)
    assert plain.station is None and kept.station is not None
    J = len(robot.actuated_joints)
    q = robot.default_vector()[None]

    def state(x, odometry=True):
        return RobotState(np.zeros((1, 3)), np.array([[0.0, 0.0, -1.0]]), q, np.zeros((1, J)),
                          np.array([[x, 0.0, 0.0]]) if odometry else None)  # fmt: skip

    cmd = np.array([[0.0, 0.0, 0.0, 0.74]])
    targets = np.tile(robot.default_vector(), (1, 1))
    for runner in (plain, kept):
        runner.act(state(0.0), cmd, targets.copy())
        runner.act(state(-0.3), cmd, targets.copy())
    assert np.allclose(kept.hist[0, 0, :4], [1.0, 0.0, 0.0, 0.74])  # walking back to the spot
    assert np.allclose(plain.hist[0, 0, :4], cmd[0])
    kept.act(state(-0.3, odometry=False), cmd, targets.copy())
    assert np.allclose(kept.hist[0, 0, :4], cmd[0])
    meta["command_space"]["station_keeping"] = {"start_m": 0.2}
    side.write_text(json.dumps(meta))
    with pytest.raises(ConfigError, match="station_keeping needs start_m, stop_m"):
        PolicyRunner(ExportedPolicy(tmp_path / "sk"), robot, 1)


def test_course_keepings_engaged_sweep_changes_the_gait_only_once_a_walk_has_been_held(tmp_path):
    """``course_keeping.engaged_sweep`` scales the stepping reference's sweep where the keeper is engaged (the
    command held ``engage_s``): the first steps of a walk, and any walk without odometry, keep the trained
    gait; a malformed value is a one-line error."""
    import json
    import shutil

    from wbvla_cli import reference_controllers
    from wbvla_cli.errors import ConfigError
    from wbvla_cli.lmo.export import ExportedPolicy
    from wbvla_cli.lmo.runtime import PolicyRunner, RobotState

    src = reference_controllers.path("x2-lmo")
    heading = {"start_m": 0.0, "stop_m": 0.03, "start_rad": 0.1, "stop_rad": 0.03, "engage_s": 0.1}
    for name, sweep in (("trained", [1.0, 1.0, 1.0]), ("late", [0.0, 0.0, 1.0])):
        shutil.copytree(src, tmp_path / name)
        meta = json.loads((tmp_path / name / "policy.json").read_text())
        meta["command_space"]["course_keeping"] = {**heading, "engaged_sweep": sweep}
        (tmp_path / name / "policy.json").write_text(json.dumps(meta))
    robot = registry.get("x2")
    J = len(robot.actuated_joints)
    q = robot.default_vector()[None]
    fwd = np.array([[1.0, 0.0, 0.0, 0.74]])

    def legs(name, odometry=True, steps=12):
        runner = PolicyRunner(ExportedPolicy(tmp_path / name), robot, 1)
        out = []
        for k in range(steps):  # walking straight ahead, on course: the keeper steers nothing
            st = RobotState(np.zeros((1, 3)), np.array([[0.0, 0.0, -1.0]]), q, np.zeros((1, J)),
                            np.array([[0.02 * k, 0.0, 0.0]]) if odometry else None)  # fmt: skip
            out.append(
                runner.act(st, fwd, np.tile(robot.default_vector(), (1, 1)))[0][0, runner.act_idx].copy()
            )
        return np.array(out), runner

    trained, _ = legs("trained")
    late, runner = legs("late")
    assert runner.course.engage == 5 and runner.course.engaged[0]
    assert np.allclose(late[:5], trained[:5])  # not yet held 0.1 s: the trained sweep
    assert not np.allclose(late[6:], trained[6:], atol=1e-4)  # held: the forward sweep off
    blind, runner = legs("late", odometry=False)
    assert np.allclose(blind, trained) and not runner.course.engaged.any()  # no odometry, no keeper
    meta["command_space"]["course_keeping"] = {**heading, "engaged_sweep": [0.5, -1.0, 1.0]}
    (tmp_path / "late" / "policy.json").write_text(json.dumps(meta))
    with pytest.raises(ConfigError, match=r"engaged_sweep \[0.5, -1.0, 1.0\] is not 3 factors"):
        PolicyRunner(ExportedPolicy(tmp_path / "late"), robot, 1)
    meta["command_space"]["course_keeping"] = {**heading, "engaged_sweep": "fast"}
    (tmp_path / "late" / "policy.json").write_text(json.dumps(meta))
    with pytest.raises(ConfigError, match="engaged_sweep fast is not 3 factors"):
        PolicyRunner(ExportedPolicy(tmp_path / "late"), robot, 1)


def test_capture_step_steers_the_sweep_where_the_base_leans_only_while_recovering():
    from wbvla_cli.lmo.runtime import GaitReference, RecoveryLatch
    from wbvla_cli.robots import registry

    latch = RecoveryLatch(3, tilt=0.1, rate=1.0, hold_steps=3, capture=5.0)
    g = np.array([[0.1, -0.04, -0.99], [0.1, -0.04, -0.99], [0.0, 0.0, -1.0]])  # leaning forward and right
    flags = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 0.0]])
    assert latch.update(g, np.zeros((3, 3))).tolist() == [True, True, False]  # the third stands upright
    d = latch.steer(flags)
    assert np.allclose(d, [[0.5, -0.2, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 0.0]])  # a flag on: the flag's sweep
    plain = RecoveryLatch(3, 0.1, 1.0, 3)
    plain.update(g, np.zeros((3, 3)))
    assert np.array_equal(plain.steer(flags), flags)  # capture 0: in place
    # the reference with the steered direction moves the swing foot forward (hip pitch down) mid-swing
    ref = GaitReference.for_robot(registry.get("x2"), 0.6, 0.6, (0.12, 0.12, 0.075))
    phase = np.full(3, 0.9)  # late in the left leg's swing
    out = ref(phase, np.ones(3, bool), d)
    hip = ref.idx[0][0]
    assert out[0, hip] < out[2, hip] - 0.01  # leaning forward: the left foot lands ahead of in-place stepping


def test_capture_step_needs_recovery_stepping_and_a_sweep():
    from wbvla_cli.errors import ConfigError
    from wbvla_cli.lmo.config import LmoEnvConfig

    base = dict(gait_period_s=0.8, gait_reference_rad=0.6, gait_sweep_rad=(0.12, 0.12, 0.075))
    LmoEnvConfig(**base, recovery_tilt=0.2, recovery_capture=5.0).validate()
    with pytest.raises(ConfigError, match="recovery_baseline_s"):
        LmoEnvConfig(**base, recovery_tilt=0.2, recovery_baseline_s=-1.0).validate()
    with pytest.raises(ConfigError, match="recovery_release_tilt"):
        LmoEnvConfig(**base, recovery_tilt=0.2, recovery_release_tilt=0.25).validate()
    with pytest.raises(ConfigError, match="recovery_baseline_posture"):
        LmoEnvConfig(
            **base, recovery_tilt=0.2, recovery_baseline_s=2.0, recovery_baseline_posture="crouch"
        ).validate()
    for bad in (dict(base, recovery_capture=5.0), dict(base, recovery_tilt=0.2, recovery_capture=-1.0),
                dict(base, recovery_tilt=0.2, gait_sweep_rad=(0.0, 0.0, 0.0), recovery_capture=5.0)):  # fmt: skip
        with pytest.raises(ConfigError, match="recovery_capture"):
            LmoEnvConfig(**bad).validate()


def test_recovery_stepping_runs_the_clock_at_a_zero_command_when_pushed_and_the_runtime_agrees(tmp_path):
    """A standing robot pushed hard: with recovery stepping the clock and the lift run although no flag is
    on, and the robot-side runtime (from the exported sidecar) turns them on at the same steps."""
    from wbvla_cli.lmo.config import PPOConfig
    from wbvla_cli.lmo.export import ExportedPolicy, export_policy
    from wbvla_cli.lmo.runtime import PolicyRunner, RobotState
    from wbvla_cli.lmo.train import make_runner

    still = {"p_still": 1.0, "still_s": [30.0, 30.0], "p_squat": 0.0}
    kw = dict(n=4, arms={"mode": "default"}, gait_period_s=0.8, gait_reference_rad=0.6, commands=still)
    dr = {"enabled": False}
    env = make_env(**kw, dr=dr, recovery_tilt=0.08, recovery_rate=0.8, recovery_hold_s=0.4,
                   recovery_baseline_s=1.0, recovery_release_tilt=0.05)  # fmt: skip
    plain = make_env(**kw, dr=dr)
    captured = make_env(**kw, dr=dr, gait_sweep_rad=(0.12, 0.12, 0.075), recovery_tilt=0.08,
                        recovery_capture=4.0)  # fmt: skip
    export_policy(make_runner(captured, PPOConfig(), tmp_path / "tb2", lambda *a: None, "cpu")[0], captured,
                  tmp_path / "cap", "lmo", 1)  # fmt: skip
    assert PolicyRunner(ExportedPolicy(tmp_path / "cap"), env.robot, 4).recovery.capture == 4.0
    runner, _ = make_runner(env, PPOConfig(), tmp_path / "tb", lambda *a: None, "cpu")
    export_policy(runner, env, tmp_path / "exp", "lmo", 1)
    rt = PolicyRunner(ExportedPolicy(tmp_path / "exp"), env.robot, 4)
    assert rt.recovery.enabled and rt.recovery.hold == 20 and rt.recovery.baseline_steps == 50
    assert rt.recovery.release == 0.05
    clock = slice(4, 6)
    for e in (env, plain):
        e.step(torch.zeros(4, e.num_actions))
        assert not np.any(e.commands.flags) and not e.stepping.any()
        e.sim.set_torso_wrench(np.tile([150.0, 0.0, 0.0], (4, 1)), np.tile([0.0, 0.0, 30.0], (4, 1)))
    rt.observe(RobotState.from_sim(env.sim), env.commands.observation)
    ran = np.zeros(4, dtype=bool)
    for k in range(15):
        for e in (env, plain):
            e.step(torch.zeros(4, e.num_actions))
            if k == 9:
                e.sim.clear_wrenches()
        obs = env.get_observations()
        rt.prev_action[:] = 0.0
        rt.observe(RobotState.from_sim(env.sim), env.commands.observation)
        assert np.array_equal(rt.stepping, env.stepping)
        assert np.array_equal(np.abs(obs["policy"][:, clock].numpy()).sum(axis=1) > 0, env.stepping)
        ran |= env.stepping
        assert (
            not plain.stepping.any()
            and not np.abs(plain.get_observations()["policy"][:, clock].numpy()).any()
        )
    assert ran.all()  # every pushed robot stepped to recover


def test_anchor_integrates_the_reference_and_holds_the_spot_at_a_zero_command():
    """The stop-and-settle terms: at a forward command the anchor runs ahead of a robot that does not walk
    (zero actions) until the leash, and the position term drops; at a zero command it stays on the spot."""
    from wbvla_cli.lmo.env import ANCHOR_LEASH_M

    weights = {"track_position": 1.0, "track_heading": 1.0}
    fwd = {"p_still": 0.0, "p_single_axis": 1.0, "axis_weights": [1.0, 0.0, 0.0], "move_s": [30.0, 30.0],
           "p_squat": 0.0}  # fmt: skip
    env = make_env(n=4, dr={"enabled": False}, arms={"mode": "default"}, reward_weights=weights, commands=fwd)
    assert env.anchor_on and not make_env(n=2).anchor_on  # off unless weighted
    env.commands.steps_left[:] = 1  # leave the initial still segment now
    err = []
    for _ in range(200):
        _, _, done, ex = env.step(torch.zeros(4, env.num_actions))
        assert not done.any()
        d = env.anchor_xy - env.sim.qpos[:, :2]
        err.append(np.linalg.norm(d, axis=1))
    assert (env.commands.flags[:, 0] != 0).all()
    err = np.array(err)
    assert err[-1].min() == pytest.approx(ANCHOR_LEASH_M, abs=1e-6)  # ran ahead, held at the leash
    assert (np.diff(err[:60], axis=0) >= -1e-6).all()  # monotone while the reference speeds up
    still = {"p_still": 1.0, "still_s": [30.0, 30.0], "p_squat": 0.0}
    calm = make_env(
        n=4, dr={"enabled": False}, arms={"mode": "default"}, reward_weights=weights, commands=still
    )
    for _ in range(50):
        calm.step(torch.zeros(4, calm.num_actions))
    assert np.linalg.norm(calm.anchor_xy - calm.sim.qpos[:, :2], axis=1).max() < 0.05


def _station_env(n=3, controller="lmo", **over):
    cmds = {"p_still": 0.5, "move_s": [0.3, 0.8], "still_s": [0.3, 0.8], "p_squat": 0.0}
    stage2 = {"observe_anchor": True, "dr": {"enabled": False}, "arms": {"mode": "default"}, "commands": cmds,
              "gait_period_s": 0.8, "gait_reference_rad": 0.6, **over}  # fmt: skip
    cfg = TrainLmoConfig(num_envs=n, threads=1, stages=(1, 2), controller=controller, stage2=stage2)
    return LmoEnv(cfg.env_config(2))


@pytest.mark.parametrize("controller", ["lmo", "velocity"])
def test_station_offset_the_runtime_rebuilds_from_odometry_matches_the_training_env(tmp_path, controller):
    """observe_anchor: the env appends (anchor - base) in the heading frame to the actor's input while the
    command is still, zeros while moving; the robot side rebuilds it from the command and odometry alone
    (discrete flags shaped at the cruise speed, or velocities as they are)."""
    from wbvla_cli.lmo.config import PPOConfig
    from wbvla_cli.lmo.export import ExportedPolicy, export_policy
    from wbvla_cli.lmo.runtime import PolicyRunner, RobotState
    from wbvla_cli.lmo.train import make_runner

    env = _station_env(controller=controller)
    assert env.cfg.commands.mode == ("discrete" if controller == "lmo" else "velocity")
    H, F = env.cfg.history, env.frame_dim
    obs = env.get_observations()
    assert obs["policy"].shape == (3, H * F + 3) and obs["privileged"].shape == (3, 23)
    runner, _ = make_runner(env, PPOConfig(), tmp_path / "tb", lambda *a: None, "cpu")
    export_policy(runner, env, tmp_path / "exp", "lmo", 2)
    pol = ExportedPolicy(tmp_path / "exp")
    assert pol.obs_dim == H * F + 3 and pol.meta["observation"]["extra"][0]["name"] == "station_offset"
    rt = PolicyRunner(pol, env.robot, 3)
    with pytest.raises(ConfigError, match="needs odometry"):
        state = RobotState.from_sim(env.sim)
        state.odometry = None
        rt.observe(state, env.commands.observation)
    rt.reset()
    rng = np.random.default_rng(0)
    seen_still = seen_moving = 0
    for step in range(150):
        rt.phase[:] = (env.phase - env.dt / env.cfg.gait_period_s) % 1.0  # the env draws its clock's start
        rt_obs = rt.observe(RobotState.from_sim(env.sim), env.commands.observation)
        np.testing.assert_allclose(rt_obs, obs["policy"].numpy(), atol=2e-5, err_msg=f"step {step}")
        still = np.abs(env.commands.observation[:, :3]).max(axis=1) < (0.5 if controller == "lmo" else 1e-3)
        block = obs["policy"].numpy()[:, H * F :]
        assert not block[~still].any()  # zeros while the command asks for motion
        seen_still += int((np.abs(block[still]).sum(axis=1) > 1e-3).sum())
        seen_moving += int((~still).sum())
        a = torch.as_tensor(rng.normal(0, 0.3, (3, 12)), dtype=torch.float32)
        obs, _, done, _ = env.step(a)
        rt.prev_action[:] = a.numpy()
        rt.reset(np.flatnonzero(done.numpy()))  # a fall: both start the episode afresh where it stands
    assert seen_still > 20 and seen_moving > 20  # both kinds of segment, offsets away from zero while still
    np.testing.assert_allclose(obs["privileged"].numpy()[:, 20:], env.anchor_offset, atol=1e-6)


def test_station_offset_mirrors_with_the_lateral_and_heading_signs_flipped():
    env = _station_env(n=2)
    m = env.mirror
    H, F = env.cfg.history, env.frame_dim
    assert list(m.policy_perm[H * F :]) == [H * F, H * F + 1, H * F + 2]
    assert list(m.policy_sign[H * F :]) == [1.0, -1.0, -1.0]
    assert len(m.policy_perm) == H * F + 3 and sorted(m.policy_perm) == list(range(H * F + 3))
    assert list(m.privileged_sign[20:]) == [1.0, -1.0, -1.0] and sorted(m.privileged_perm) == list(range(23))


def test_an_init_without_the_station_offset_is_widened_and_acts_as_before(tmp_path):
    """--init from a policy trained without observe_anchor: zero weights for the new inputs, so the widened
    actor gives the old actor's actions whatever the offset, and the critic the old values."""
    from wbvla_cli.lmo.config import PPOConfig
    from wbvla_cli.lmo.train import load_weights, make_runner, save_runner

    plain = make_env(stage=2, n=2, dr={"enabled": False}, gait_period_s=0.8, gait_reference_rad=0.6)
    r0, _ = make_runner(plain, PPOConfig(), tmp_path / "tb0", lambda *a: None, "cpu")
    with torch.no_grad():  # a normaliser that is not the identity, so the columns' alignment matters
        r0.alg.actor.obs_normalizer._mean.uniform_(-1, 1)
        r0.alg.critic.obs_normalizer._mean.uniform_(-1, 1)
    save_runner(r0, tmp_path / "plain.pt", 10)
    env = _station_env(n=2)
    r1, _ = make_runner(env, PPOConfig(), tmp_path / "tb1", lambda *a: None, "cpu")
    load_weights(r1, tmp_path / "plain.pt", full=False)
    obs = env.get_observations()
    for r in (r0, r1):
        r.alg.actor.eval()
        r.alg.critic.eval()
    wide = obs["policy"].clone()
    wide[:, -3:] = torch.tensor([0.7, -0.4, 0.3])
    narrow = TensorDict({"policy": wide[:, :-3], "privileged": obs["privileged"][:, :20]}, batch_size=[2])
    with torch.no_grad():
        a0 = r0.alg.actor(narrow, stochastic_output=False)
        a1 = r1.alg.actor(TensorDict({"policy": wide, "privileged": obs["privileged"]}, batch_size=[2]),
                          stochastic_output=False)  # fmt: skip
        v0 = r0.alg.critic(narrow)
        v1 = r1.alg.critic(TensorDict({"policy": wide, "privileged": obs["privileged"]}, batch_size=[2]))
    torch.testing.assert_close(a1, a0)
    torch.testing.assert_close(v1, v0)
    with pytest.raises(RunError, match="does not fit"):  # a checkpoint of another network still does not
        other = make_env(stage=1, n=2, dr={"enabled": False})
        r2, _ = make_runner(other, PPOConfig(), tmp_path / "tb2", lambda *a: None, "cpu")
        save_runner(r2, tmp_path / "other.pt", 1)
        load_weights(r1, tmp_path / "other.pt", full=False)


def test_station_offset_refuses_a_drawn_goal_speed_a_robot_could_not_rebuild():
    with pytest.raises(ConfigError, match="fixed goal speed"):
        make_env(stage=2, n=1, observe_anchor=True, commands={"goal": "uniform"})


def test_station_offset_anchor_stop_re_anchors_where_the_robot_is_when_the_command_drops():
    """A robot that stood still through a 1 s walk command: the trained anchor ("reference") tells it to cover
    the walk (the offset ahead, up to the leash); "stop" re-anchors where it stands when the command drops, so
    only the coasting reference is left; both agree while the command asks for motion (zeros)."""
    from wbvla_cli.lmo.runtime import StationOffset

    spec = {"name": "station_offset", "scale": [4.0, 4.0, 2.0], "leash_m": 0.5, "leash_rad": 0.6}
    space = {"mode": "velocity"}
    ref = StationOffset(1, spec, space, 0.02)
    stop = StationOffset(1, {**spec, "anchor": "stop"}, space, 0.02)
    still = np.zeros((1, 3))  # odometry: the robot does not move at all
    walk, halt = np.array([[0.3, 0.0, 0.0, 0.0]]), np.zeros((1, 4))
    for sk in (ref, stop):
        assert not sk(halt, still).any()  # a fresh start anchors where it stands
    for _ in range(50):
        for sk in (ref, stop):
            assert not sk(walk, still).any()
    a, b = ref(halt, still), stop(halt, still)
    assert a[0, 0] == pytest.approx(4.0 * 0.3, abs=0.02)  # the walk's 0.3 m still to cover (scaled by 4)
    assert abs(b[0, 0]) < 1e-9 and not b[0, 1:].any()  # velocity: no coast, the robot is where it stopped
    for _ in range(10):  # the re-anchored spot holds while the command stays at zero
        assert abs(stop(halt, still)[0, 0]) < 1e-9
    with pytest.raises(ConfigError, match="anchor must be reference or stop"):
        StationOffset(1, {**spec, "anchor": "drop"}, space, 0.02)


def test_sidecar_variant_sets_the_station_anchor_and_the_shipped_run_time(tmp_path):
    """examples/sidecar_variant.py on a run's export: ``--station-anchor stop`` and ``--run-time`` (what
    examples/ship_reference_policy.py writes into a shipped sidecar) load as the runtime loads them; a sidecar
    without the observed offset is refused in one line, and no directory is left."""
    import subprocess
    import sys
    from pathlib import Path

    from wbvla_cli.lmo.config import PPOConfig
    from wbvla_cli.lmo.export import ExportedPolicy, export_policy
    from wbvla_cli.lmo.runtime import PolicyRunner
    from wbvla_cli.lmo.train import make_runner

    env = _station_env(n=1, recovery_tilt=0.2, recovery_rate=2.0, recovery_hold_s=0.8)
    runner, _ = make_runner(env, PPOConfig(), tmp_path / "tb", lambda *a: None, "cpu")
    export_policy(runner, env, tmp_path / "exp", "lmo", 2)
    script = Path(__file__).resolve().parents[2] / "examples" / "sidecar_variant.py"
    var = tmp_path / "var"
    p = subprocess.run([sys.executable, str(script), str(tmp_path / "exp"), str(var), "--station-anchor", "stop",
                        "--run-time"], capture_output=True, text=True)  # fmt: skip
    assert p.returncode == 0, p.stderr
    rt = PolicyRunner(ExportedPolicy(var), env.robot, 1)
    assert rt.station_offset is not None and rt.station_offset.anchor == "stop"
    assert rt.recovery.baseline_steps == 100 and rt.recovery.release == pytest.approx(0.1)
    assert rt.station is not None  # station keeping, as shipped
    assert PolicyRunner(ExportedPolicy(tmp_path / "exp"), env.robot, 1).station_offset.anchor == "reference"
    bad = subprocess.run([sys.executable, str(script), "x2-lmo", str(tmp_path / "bad"), "--station-anchor", "stop"],
                         capture_output=True, text=True)  # fmt: skip
    assert bad.returncode == 2 and "no observed station offset" in bad.stderr
    assert "Traceback" not in bad.stderr
    assert not (tmp_path / "bad").exists() and not (tmp_path / "bad.tmp").exists()
