import numpy as np
import pytest

from wbvla_cli.lmo.commands import (
    CommandConfig,
    CommandSampler,
    ReferenceShaper,
    SegmentTracker,
    ShapingConfig,
    wrap_angle,
)

DT = 0.02


def _run(shaper, flags, goal, steps):
    out = []
    for _ in range(steps):
        v, _ = shaper.step(flags, goal, np.full(len(flags), 0.7))
        out.append(v.copy())
    return np.array(out)


def test_shaping_reaches_exact_steady_state_without_overshoot():
    sh = ReferenceShaper(3, ShapingConfig(), DT)
    sh.reset(np.arange(3), np.full(3, 0.7))
    flags = np.array([[1.0, 0, 0], [0, -1.0, 0], [0, 0, 1.0]])
    goal = np.array([[0.3, 0, 0], [0, 0.25, 0], [0, 0, 0.6]])
    v = _run(sh, flags, goal, 400)
    target = flags * goal
    np.testing.assert_array_equal(v[-1], target)  # exact steady state s * v_goal
    # monotone approach, never beyond the target
    mag = np.abs(v)
    assert (np.diff(mag, axis=0) >= -1e-15).all()
    assert (mag <= np.abs(target) + 1e-15).all()
    # it ramps: the first step is far from the target
    assert np.abs(v[0]).max() < 0.5 * np.abs(target).max()


def test_shaping_rate_is_bounded_on_switch_on_off_and_reversal():
    sh = ReferenceShaper(1, ShapingConfig(smoothing=0.15, alpha=2.5), DT)
    sh.reset(np.arange(1), np.full(1, 0.7))
    goal = np.array([[0.4, 0.0, 0.0]])
    seq = [np.array([[1.0, 0, 0]])] * 80 + [np.array([[-1.0, 0, 0]])] * 80 + [np.zeros((1, 3))] * 120
    vs = [np.zeros(3)]
    for f in seq:
        v, _ = sh.step(f, goal, np.full(1, 0.7))
        vs.append(v[0].copy())
    vs = np.array(vs)
    bound = sh.max_step_change(0.4)
    assert np.abs(np.diff(vs[:, 0])).max() <= bound + 1e-12
    assert vs[80, 0] == pytest.approx(0.4, abs=1e-3)
    assert vs[160, 0] == pytest.approx(-0.4, abs=1e-3)
    assert vs[-1, 0] == 0.0  # back to exactly zero on switch-off
    assert vs[:, 0].max() <= 0.4 + 1e-12 and vs[:, 0].min() >= -0.4 - 1e-12


def test_height_reference_moves_at_bounded_rate():
    cfg = ShapingConfig(height_rate_mps=0.25)
    sh = ReferenceShaper(1, cfg, DT)
    sh.reset(np.arange(1), np.full(1, 0.70))
    hs = [sh.step(np.zeros((1, 3)), np.zeros((1, 3)), np.full(1, 0.55))[1][0] for _ in range(60)]
    assert np.abs(np.diff([0.70] + hs)).max() <= 0.25 * DT + 1e-12
    assert hs[-1] == pytest.approx(0.55)


def test_wrap_angle():
    np.testing.assert_allclose(
        wrap_angle(np.array([np.pi + 0.1, -np.pi - 0.1, 0.3])), [-np.pi + 0.1, np.pi - 0.1, 0.3]
    )


def test_segment_tracker_charges_heading_drift_only_without_yaw_intent():
    tr = SegmentTracker(2, settle_speed=0.05, settle_timeout_steps=10)
    tr.reset(np.arange(2))
    # env 0: forward, heading drifts across the +-pi cut from 3.1 to -3.1 (0.083 rad); env 1: turning
    flags_on = np.array([[1.0, 0, 0], [0, 0, 1.0]])
    yaw = np.array([3.1, 0.0])
    ended, j = tr.step(flags_on, yaw, np.array([0.3, 0.3]))
    assert not ended.any()
    for _ in range(5):
        ended, j = tr.step(flags_on, np.array([3.1, 0.5]), np.array([0.3, 0.3]))
    off = np.zeros((2, 3))
    ended, j = tr.step(off, np.array([-3.1, 1.0]), np.array([0.3, 0.3]))  # stopping, not yet settled
    assert not ended.any()
    ended, j = tr.step(off, np.array([-3.1, 1.0]), np.array([0.01, 0.01]))  # settled
    assert ended.all()
    assert j[0] == pytest.approx(2 * np.pi - 6.2, abs=1e-9)
    assert j[1] == 0.0  # yaw intent: not charged


def test_segment_ends_after_timeout_when_base_never_settles():
    tr = SegmentTracker(1, settle_speed=0.05, settle_timeout_steps=3)
    tr.reset(np.arange(1))
    tr.step(np.array([[0, 1.0, 0]]), np.array([0.0]), np.array([1.0]))
    outs = [tr.step(np.zeros((1, 3)), np.array([0.2]), np.array([1.0]))[0][0] for _ in range(3)]
    assert outs == [False, False, True]


def test_command_sampler_discrete_fixed_goal_is_the_cruising_speed():
    rng = np.random.default_rng(0)
    cfg = CommandConfig(goal="fixed", cruise=(0.3, 0.25, 0.35), p_still=0.2)
    s = CommandSampler(500, cfg, DT, 0.74, rng)
    s.reset(np.arange(500))
    s.resample(np.arange(500))
    assert set(np.unique(s.flags)) <= {-1.0, 0.0, 1.0}
    on = s.flags != 0
    np.testing.assert_allclose(s.v_goal[on], np.broadcast_to([0.3, 0.25, 0.35], (500, 3))[on])
    assert (s.v_goal[~on] == 0).all()
    still = ~on.any(axis=1)
    assert 0.05 < still.mean() < 0.4
    assert (s.h_star <= 0.74 + 1e-12).all() and (s.h_star >= 0.74 - 0.15 - 1e-12).all()
    obs = s.observation
    assert obs.shape == (500, 4)
    np.testing.assert_array_equal(obs[:, :3], s.flags)


def test_command_sampler_uniform_goal_and_velocity_mode_ranges():
    rng = np.random.default_rng(1)
    s = CommandSampler(2000, CommandConfig(goal="uniform", v_max=(0.5, 0.4, 0.6)), DT, 0.74, rng)
    s.resample(np.arange(2000))
    assert (s.v_goal <= np.array([0.5, 0.4, 0.6])).all() and (s.v_goal >= 0).all()
    assert s.v_goal[s.flags[:, 0] != 0, 0].std() > 0.1  # spread over [0, v_max]
    v = CommandSampler(2000, CommandConfig(mode="velocity", v_max=(0.5, 0.4, 0.6)), DT, 0.74, rng)
    v.resample(np.arange(2000))
    cmd = v.observation[:, :3]
    assert (np.abs(cmd) <= np.array([0.5, 0.4, 0.6])).all()
    assert len(np.unique(cmd[:, 0])) > 100  # continuous


def test_command_sampler_axis_weights_set_how_often_each_axis_moves():
    rng = np.random.default_rng(2)
    cfg = CommandConfig(goal="fixed", p_still=0.0, p_single_axis=1.0, axis_weights=(1.0, 0.0, 3.0))
    s = CommandSampler(4000, cfg, DT, 0.74, rng)
    s.resample(np.arange(4000))
    on = s.flags != 0
    assert (on.sum(axis=1) == 1).all() and not on[:, 1].any()  # one axis each, never lateral
    assert on[:, 2].mean() == pytest.approx(0.75, abs=0.03)
