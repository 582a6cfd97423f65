"""Each reward term against a hand-computed case (two envs: the term's interesting case and a neutral one)."""

import math

import numpy as np
import pytest

from wbvla_cli.lmo import rewards as R

N, L = 2, 12


def state(**kw) -> R.RewardState:
    base = dict(
        dt=0.02,
        lin_vel=np.zeros((N, 3)),
        ang_vel=np.zeros((N, 3)),
        gravity=np.tile([0.0, 0.0, -1.0], (N, 1)),
        v_ref=np.zeros((N, 3)),
        base_height=np.full(N, 0.74),
        h_ref=np.full(N, 0.74),
        moving=np.array([True, False]),
        q=np.zeros((N, L)),
        qd=np.zeros((N, L)),
        qd_prev=np.zeros((N, L)),
        q_default=np.zeros(L),
        q_target=np.zeros((N, L)),
        q_lower=np.full(L, -1.0),
        q_upper=np.full(L, 1.0),
        qd_limit=np.full(L, 10.0),
        tau=np.zeros((N, L)),
        tau_limit=np.full(L, 100.0),
        kp=np.full(L, 200.0),
        knee_ref=np.zeros((N, 2)),
        knee_idx=np.array([3, 9]),
        hip_idx=np.array([1, 2, 7, 8]),
        ankle_idx=np.array([5, 11]),
        roll_idx=np.array([1, 5, 7, 11]),
        action=np.zeros((N, L)),
        action_prev=np.zeros((N, L)),
        action_prev2=np.zeros((N, L)),
        foot_contact=np.ones((N, 2), dtype=bool),
        first_contact=np.zeros((N, 2), dtype=bool),
        air_time=np.zeros((N, 2)),
        foot_z=np.zeros((N, 2)),
        foot_vel=np.zeros((N, 2, 3)),
        foot_force=np.tile([0.0, 0.0, 170.0], (N, 2, 1)),
        foot_corner_z=np.zeros((N, 2, 4)),
        foot_y=np.tile([0.1, -0.1], (N, 1)),
        foot_toe_heel_y=np.tile([[0.1, 0.1], [-0.1, -0.1]], (N, 1, 1)),
        knee_y=np.tile([0.1, -0.1], (N, 1)),
        j_dir=np.zeros(N),
    )
    base.update(kw)
    return R.RewardState(**base)


P = R.RewardParams()


def test_tracking_kernels():
    s = state(lin_vel=np.array([[0.2, 0.1, 0.0], [0.0, 0.0, 0.0]]), v_ref=np.array([[0.3, 0.0, 0.0], [0.0, 0, 0]]),
              ang_vel=np.array([[0, 0, 0.5], [0, 0, 0]]), base_height=np.array([0.64, 0.74]))  # fmt: skip
    np.testing.assert_allclose(R.track_lin_x(s, P), [math.exp(-4 * 0.01), 1.0])
    np.testing.assert_allclose(R.track_lin_y(s, P), [math.exp(-4 * 0.01), 1.0])
    np.testing.assert_allclose(R.track_yaw(s, P), [math.exp(-4 * 0.25), 1.0])
    np.testing.assert_allclose(R.track_height(s, P), [math.exp(-4 * 0.01), 1.0])


def test_velocity_and_orientation_penalties():
    s = state(lin_vel=np.array([[0, 0, 0.3], [0, 0, -0.3]]), ang_vel=np.array([[0.1, 0.2, 5.0], [0, 0, 0]]),
              gravity=np.array([[0.1, -0.2, -0.97], [0, 0, -1]]))  # fmt: skip
    np.testing.assert_allclose(R.lin_vel_z(s, P), [0.09, 0.09])  # squared: sinking is penalised too
    np.testing.assert_allclose(R.ang_vel_xy(s, P), [0.05, 0.0])
    np.testing.assert_allclose(R.orientation(s, P), [0.05, 0.0])


def test_joint_deviation_terms_use_the_documented_joints():
    q = np.zeros((N, L))
    q[0, [0, 1, 2, 3, 4, 5]] = [0.5, 0.1, 0.2, 0.3, 0.4, 0.1]  # hip pitch 0.5 is free
    s = state(q=q, knee_ref=np.array([[0.1, 0.0], [0.0, 0.0]]))
    np.testing.assert_allclose(R.hip_deviation(s, P), [0.01 + 0.04, 0.0])
    np.testing.assert_allclose(R.ankle_deviation(s, P), [0.01, 0.0])
    np.testing.assert_allclose(R.knee_deviation(s, P), [(0.3 - 0.1) ** 2, 0.0])


def test_limits_and_acceleration():
    q = np.zeros((N, L))
    q[0, 0] = 0.99  # soft limit at 0.95
    qd = np.zeros((N, L))
    qd[0, 0] = 12.0  # soft velocity limit 9.5
    qd_prev = np.zeros((N, L))
    qd_prev[0, 0] = 11.0
    tau = np.zeros((N, L))
    tau[0, 1] = -99.0  # soft torque limit 95
    s = state(q=q, qd=qd, qd_prev=qd_prev, tau=tau)
    np.testing.assert_allclose(R.dof_pos_limits(s, P), [0.04, 0.0], atol=1e-12)
    np.testing.assert_allclose(R.dof_vel_limits(s, P), [2.5, 0.0])
    np.testing.assert_allclose(R.dof_vel(s, P), [144.0, 0.0])
    np.testing.assert_allclose(R.dof_acc(s, P), [(1.0 / 0.02) ** 2, 0.0])
    np.testing.assert_allclose(R.torque_limits(s, P), [4.0, 0.0])
    np.testing.assert_allclose(R.torques(s, P), [99.0**2 / 200.0, 0.0])


def test_feet_terms():
    first = np.array([[True, False], [True, False]])
    air = np.array([[0.7, 0.0], [0.7, 0.0]])
    contact = np.array([[True, False], [True, True]])
    fv = np.zeros((N, 2, 3))
    fv[0, 1] = [0.3, 0.4, 0.1]  # swing foot moving at 0.5 m/s
    fv[1, 0] = [0.3, 0.4, 0.0]  # stance foot slipping at 0.5 m/s
    fz = np.array([[0.03, 0.03], [0.0, 0.0]])
    s = state(first_contact=first, air_time=air, foot_contact=contact, foot_vel=fv, foot_z=fz)
    np.testing.assert_allclose(R.feet_air_time(s, P), [0.2, 0.0])  # pays only while moving
    np.testing.assert_allclose(R.foot_clearance(s, P), [(0.08 - 0.03) ** 2 * 0.5, 0.0])
    np.testing.assert_allclose(R.no_fly(s, P), [1.0, 0.0])
    np.testing.assert_allclose(R.foot_slip(s, P), [0.0, 0.5])


def test_spacing_is_a_penalty_below_d_min_only():
    s = state(foot_y=np.array([[0.05, -0.05], [0.2, -0.2]]), knee_y=np.array([[0.02, -0.02], [0.1, -0.1]]))
    np.testing.assert_allclose(R.feet_spacing(s, P), [0.1 - 0.16, 0.0])
    np.testing.assert_allclose(R.knee_spacing(s, P), [0.04 - 0.16, 0.0])
    w = R.PAPER_WEIGHTS["feet_spacing"][0]
    assert w > 0 and (w * R.feet_spacing(s, P) <= 0).all()


def test_parallelism_and_contact_forces():
    corners = np.zeros((N, 2, 4))
    corners[0, 0] = [0.0, 0.0, 0.02, 0.02]  # tilted sole: variance 1e-4
    toe_heel = np.tile([[0.1, 0.1], [-0.1, -0.1]], (N, 1, 1))
    toe_heel[0, 0] = [0.14, 0.1]  # toe out: gaps (0.24, 0.2), variance 4e-4
    force = np.tile([0.0, 0.0, 170.0], (N, 2, 1))
    force[0, 0] = [600.0, 0.0, 150.0]  # stumble: |Fxy| > 3 Fz
    force[1, 1] = [0.0, 0.0, 620.0]  # 120 N above the 500 N threshold
    fv = np.zeros((N, 2, 3))
    fv[1, 1, 2] = -0.5
    s = state(foot_corner_z=corners, foot_toe_heel_y=toe_heel, foot_force=force, foot_vel=fv)
    np.testing.assert_allclose(R.feet_ground_parallel(s, P), [1e-4, 0.0], atol=1e-12)
    np.testing.assert_allclose(R.feet_parallel(s, P), [4e-4, 0.0], atol=1e-12)
    np.testing.assert_allclose(R.foot_stumble(s, P), [1.0, 0.0])
    np.testing.assert_allclose(R.feet_contact_forces(s, P), [0.0, 120.0])
    np.testing.assert_allclose(R.contact_momentum(s, P), [0.0, -310.0])


def test_action_terms():
    a = np.zeros((N, L))
    a[0, 1] = 1.0
    a1 = np.zeros((N, L))
    a1[0, 1] = 0.5
    a2 = np.zeros((N, L))
    a2[0, 1] = 0.5
    tgt = np.zeros((N, L))
    tgt[1, 0] = 1.3
    tgt[1, 4] = -1.1
    s = state(action=a, action_prev=a1, action_prev2=a2, q_target=tgt)
    np.testing.assert_allclose(R.action_rate(s, P), [0.25, 0.0])
    np.testing.assert_allclose(R.action_smoothness(s, P), [0.25, 0.0])
    np.testing.assert_allclose(R.roll_action_zero(s, P), [1.0, 0.0])
    np.testing.assert_allclose(R.action_vanish(s, P), [0.0, 0.4])


def test_stand_still_only_when_flags_are_zero():
    a = np.ones((N, L)) * 0.5
    s = state(action=a)
    np.testing.assert_allclose(R.stand_still(s, P), [0.0, 12 * 0.25])


def test_power_and_tracking_error():
    tau = np.zeros((N, L))
    qd = np.zeros((N, L))
    tau[0, 0], qd[0, 0] = 10.0, -2.0  # power -20 W
    q = np.zeros((N, L))
    q[1, 2] = 0.1
    s = state(tau=tau, qd=qd, q=q)
    np.testing.assert_allclose(R.joint_power(s, P), [20.0 + 0.2 * 400.0, 0.0])
    np.testing.assert_allclose(R.joint_tracking_error(s, P), [0.0, 0.01])


def test_compute_sums_weighted_dt_scaled_terms_and_skips_zero_weights():
    s = state(j_dir=np.array([0.5, 0.0]), lin_vel=np.array([[0, 0, 0.1], [0, 0, 0]]))
    total, terms = R.compute(s, P, {"direction": -1.0, "lin_vel_z": -0.5, "stand_still": 0.0})
    assert set(terms) == {"direction", "lin_vel_z"}
    np.testing.assert_allclose(total, [0.02 * (-0.5 - 0.5 * 0.01), 0.0])


def test_paper_table_weights():
    w1, w2 = R.stage_weights(1), R.stage_weights(2)
    # the paper's table covers every term but wbvla's additions: the gait clock's two and the anchor's two
    extra = set(R.GAIT_WEIGHTS) | set(R.ANCHOR_WEIGHTS)
    assert set(w1) | extra == set(R.TERMS) and not set(w1) & extra
    assert all(w == (0.0, 0.0) for w in R.ANCHOR_WEIGHTS.values())  # off unless a config weights them
    assert (w1["track_lin_x"], w2["track_lin_x"]) == (1.5, 1.8)
    assert (w1["lin_vel_z"], w2["lin_vel_z"]) == (-0.5, -0.75)
    assert (w1["stand_still"], w2["stand_still"]) == (-0.05, -0.1)
    assert (w1["roll_action_zero"], w2["roll_action_zero"]) == (-0.05, -0.1)
    assert w1["direction"] == 0.0 and w2["direction"] < 0
    assert w1["dof_acc"] == pytest.approx(-2.5e-7)


def test_anchor_terms_score_the_offset_from_the_integrated_reference():
    s = state(pos_err=np.array([[0.1, 0.0], [0.0, 0.0]]), yaw_err=np.array([0.0, 0.3]))
    np.testing.assert_allclose(R.track_position(s, P), [math.exp(-20.0 * 0.01), 1.0])
    np.testing.assert_allclose(R.track_heading(s, P), [1.0, math.exp(-10.0 * 0.09)])
    # an environment without an anchor pays nothing
    assert not R.track_position(state(), P).any() and not R.track_heading(state(), P).any()


def test_every_term_gives_the_same_on_torch_tensors_as_on_numpy():
    """The terms are written once against the Array API: random states (contacts, swings, limits crossed) give
    the same values from torch tensors as from numpy arrays, and torch in gives torch out."""
    import torch

    rng = np.random.default_rng(3)
    n = 64
    kw = {}
    for name, v in state().__dict__.items():
        if name in ("dt", "xp") or v is None:
            continue
        if name.endswith("_idx"):
            kw[name] = v
        elif v.dtype == bool:
            kw[name] = rng.random((n,) + v.shape[1:]) < 0.5 if v.ndim > 1 or name == "moving" else v
        elif v.shape[:1] == (N,):
            kw[name] = rng.normal(0.0, 1.5, (n,) + v.shape[1:])
        else:
            kw[name] = v
    kw["stance_ref"] = rng.random((n, 2)) < 0.5
    kw["pos_err"], kw["yaw_err"] = rng.normal(0, 0.3, (n, 2)), rng.normal(0, 0.3, n)
    s_np = R.RewardState(dt=0.02, **kw)
    s_t = R.RewardState(dt=0.02, **{k: torch.as_tensor(v) for k, v in kw.items()})
    for name, term in R.TERMS.items():
        a, b = term(s_np, P), term(s_t, P)
        assert isinstance(b, torch.Tensor) and b.shape == (n,), name
        np.testing.assert_allclose(b.numpy(), a, rtol=1e-10, atol=1e-12, err_msg=name)
    weights = {k: 1.0 for k in R.TERMS}
    tot_np, _ = R.compute(s_np, P, weights)
    tot_t, _ = R.compute(s_t, P, weights)
    np.testing.assert_allclose(tot_t.numpy(), tot_np, rtol=1e-10)
