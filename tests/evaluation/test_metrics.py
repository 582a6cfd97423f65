import numpy as np
import pytest

from wbvla_cli.evaluation import metrics as M
from wbvla_cli.evaluation.protocols import ComsConfig, PushSchedule


def test_reference_integrates_the_commanded_velocity():
    p, y = M.integrate_reference(np.zeros((1, 2)), np.zeros(1), np.array([[0.3, 0.0, 0.0]]), 0.02, 250)
    np.testing.assert_allclose(p, [[1.5, 0.0]], atol=1e-12)
    p, y = M.integrate_reference(
        np.array([[1.0, 2.0]]), np.array([np.pi / 2]), np.array([[0.0, 0.3, 0.0]]), 0.02, 250
    )
    np.testing.assert_allclose(p, [[-0.5, 2.0]], atol=1e-12)  # lateral in a frame facing +y: toward -x
    p, y = M.integrate_reference(np.zeros((1, 2)), np.zeros(1), np.array([[0.0, 0.0, 0.3]]), 0.02, 250)
    np.testing.assert_allclose(y, [1.5]) and np.testing.assert_allclose(p, [[0.0, 0.0]])


def test_overshoot_of_a_tenth_gives_a_tenth():
    T = 500
    pos = np.tile([[1.6, 0.0]], (T, 1, 1))  # settled 0.1 m beyond the 1.5 m reference
    yaw = np.zeros((T, 1))
    pe, ye = M.settling_errors(pos, yaw, np.array([[1.5, 0.0]]), np.zeros(1))
    assert pe[0] == pytest.approx(0.1) and ye[0] == 0.0


def test_yaw_error_wraps_around_pi():
    yaw = np.full((10, 2), np.pi - 0.05)
    ref = np.array([-np.pi + 0.05, np.pi - 0.05])
    _, ye = M.settling_errors(np.zeros((10, 2, 2)), yaw, np.zeros((2, 2)), ref)
    np.testing.assert_allclose(ye, [0.1, 0.0], atol=1e-12)


def test_com_sway_of_a_sinusoid():
    t = np.arange(0, 10, 0.02)
    A = 0.02
    com = np.stack([A * np.sin(2 * np.pi * 0.5 * t) + 0.3, np.full_like(t, -0.1)], axis=1)[:, None, :]
    assert M.com_sway(com)[0] == pytest.approx(A / np.sqrt(2), rel=1e-3)
    w = 2 * np.pi / 5.0  # two whole revolutions in 10 s
    circle = np.stack([A * np.cos(w * t), A * np.sin(w * t)], axis=1)[:, None, :]
    assert M.com_sway(circle)[0] == pytest.approx(A, rel=1e-2)


def test_mean_std_of_nothing_is_none():
    assert M.mean_std(np.array([])) == (None, None)
    assert M.mean_std(np.array([1.0, 3.0])) == (2.0, 1.0)


def test_push_schedule_force_torque_duration_and_interval():
    cfg = ComsConfig()
    sch = PushSchedule(64, cfg, np.random.default_rng(0), start_s=0.0)
    dt = 0.02
    on_steps = np.zeros(64, dtype=int)
    for k in range(int(20 / dt)):
        f, tau = sch.wrench(k * dt)
        assert (np.linalg.norm(f[:, :2], axis=1) <= 150.0 + 1e-9).all() and (f[:, 2] == 0).all()
        assert (np.abs(tau[:, 2]) <= 30.0 + 1e-9).all() and (tau[:, :2] == 0).all()
        on_steps += np.linalg.norm(f, axis=1) > 0
    for i in range(64):
        ev = sch.events[i]
        gaps = np.diff([e[0] for e in ev])
        assert ((gaps >= 2.0 - 1e-9) & (gaps <= 3.0 + 1e-9)).all()
        assert 6 <= len(ev) <= 10
        # 0.2 s = 10 control periods per push (a push that starts near the end is cut at 20 s)
        expected = sum(min(10, int(round((20.0 - e[0]) / dt))) for e in ev)
        assert on_steps[i] == expected
    mags = np.array([e[1] for ev in sch.events for e in ev])
    assert mags.max() > 120 and mags.min() >= 0


def test_push_reaches_the_torso_in_the_simulator():
    from wbvla_cli.robots import registry
    from wbvla_cli.sim.batched import BatchedSim
    from wbvla_cli.sim.scene import build_scene

    sim = BatchedSim(build_scene(registry.get("x2")), 2)
    sim.set_torso_wrench(np.array([[100.0, 0, 0], [0, 0, 0]]), np.array([[0, 0, 20.0], [0, 0, 0]]))
    t = sim.default_targets[None].repeat(2, 0)
    v0 = sim.base_lin_vel_world[:, 0].copy()
    for _ in range(10):
        sim.step(t)
    np.testing.assert_allclose(sim._xfrc[0, sim.scene.torso_id], [100, 0, 0, 0, 0, 20])
    dv = sim.base_lin_vel_world[:, 0] - v0
    assert (
        dv[0] > 0.2 and abs(dv[1]) < 0.05
    )  # 100 N for 0.2 s on ~35 kg: ~0.57 m/s minus what the feet resist


def test_lmo_controllers_get_discrete_flags_and_velocity_controllers_velocities():
    from wbvla_cli.lmo.controllers import ExportedController

    cmd = np.array([[0.3, 0.0, 0.0, 0.7], [0.0, -0.3, 0.0, 0.7], [0.0, 0.0, 0.3, 0.6]])
    lmo = ExportedController.__new__(ExportedController)
    lmo.mode = "discrete"
    np.testing.assert_array_equal(
        lmo.to_policy_command(cmd), [[1, 0, 0, 0.7], [0, -1, 0, 0.7], [0, 0, 1, 0.6]]
    )
    vel = ExportedController.__new__(ExportedController)
    vel.mode = "velocity"
    np.testing.assert_array_equal(vel.to_policy_command(cmd), cmd)


def test_commanded_progress_tells_walking_from_standing():
    p0 = np.zeros((4, 2))
    y0 = np.array([0.0, np.pi / 2, 0.0, 0.0])
    cmd = np.array([[0.3, 0, 0], [0, 0.3, 0], [0, 0, -0.3], [-0.3, 0, 0]])
    pos_end = np.array([[1.5, 0.0], [-0.75, 0.0], [0.0, 0.0], [0.0, 0.0]])  # all / half / - / standing still
    yaw_end = np.array([0.0, np.pi / 2, -1.5, 0.0])
    np.testing.assert_allclose(
        M.commanded_progress(pos_end, yaw_end, p0, y0, cmd, 5.0), [1.0, 0.5, 1.0, 0.0], atol=1e-12
    )
