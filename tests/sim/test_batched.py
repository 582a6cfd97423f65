from __future__ import annotations

import mujoco
import numpy as np
import pytest

from wbvla_cli import robots
from wbvla_cli.errors import ConfigError
from wbvla_cli.robots.posture import compensated_targets
from wbvla_cli.sim.batched import BatchedSim, quat_to_mat, yaw_of
from wbvla_cli.sim.delay import DelayLine
from wbvla_cli.sim.randomization import DomainRandomization, Randomizer
from wbvla_cli.sim.scene import PROP_KINDS, Prop, SceneSpec, build_scene


@pytest.fixture(scope="module")
def scene():
    return build_scene(robots.get("x2"))


def _targets(scene, n, rng):
    base = compensated_targets(scene, scene.robot.default_vector())
    return base + 0.05 * rng.standard_normal((n, len(base)))


@pytest.mark.parametrize("threads", [1, 2])
def test_batched_equals_single_env_runs(scene, threads):
    n, steps, dec = 6, 40, 4
    rng = np.random.default_rng(0)
    sim = BatchedSim(scene, n, threads=threads, decimation=dec)
    # distinct initial states
    q0 = np.repeat(sim.standing_qpos()[None], n, 0)
    q0[:, scene.qpos_adr] += 0.02 * rng.standard_normal((n, scene.num_joints))
    sim.reset(None, qpos=q0)
    targets = [_targets(scene, n, rng) for _ in range(steps)]
    for u in targets:
        sim.step(u)
    m = scene.model
    for i in range(n):
        d = mujoco.MjData(m)
        d.qpos[:] = q0[i]
        d.ctrl[:] = q0[i][scene.qpos_adr]
        mujoco.mj_forward(m, d)
        for u in targets:
            d.ctrl[:] = u[i]
            mujoco.mj_step(m, d, nstep=dec)
        np.testing.assert_allclose(sim.qpos[i], d.qpos, rtol=0, atol=1e-9)
        np.testing.assert_allclose(sim.qvel[i], d.qvel, rtol=0, atol=1e-9)


def test_per_env_reset_and_state_round_trip(scene):
    rng = np.random.default_rng(1)
    sim = BatchedSim(scene, 3)
    for _ in range(10):
        sim.step(_targets(scene, 3, rng))
    saved = sim.get_state()
    after = [sim.step(u) or sim.qpos.copy() for u in [_targets(scene, 3, rng) for _ in range(5)]]
    moved = sim.qpos.copy()
    sim.reset([1])
    np.testing.assert_allclose(sim.qpos[1], sim.standing_qpos())
    np.testing.assert_array_equal(sim.qpos[0], moved[0])
    sim.set_state(saved)
    rng2 = np.random.default_rng(1)
    [_targets(scene, 3, rng2) for _ in range(10)]
    for u, q in zip([_targets(scene, 3, rng2) for _ in range(5)], after, strict=True):
        sim.step(u)
        np.testing.assert_array_equal(sim.qpos, q)


def test_reads_have_documented_shapes_and_values(scene):
    sim = BatchedSim(scene, 2)
    assert sim.base_pos.shape == (2, 3) and sim.joint_pos.shape == (2, scene.num_joints)
    np.testing.assert_allclose(sim.projected_gravity, [[0, 0, -1]] * 2, atol=1e-9)
    np.testing.assert_allclose(sim.joint_pos[0], scene.robot.default_vector(), atol=1e-12)
    assert sim.com.shape == (2, 3) and 0.5 < sim.com[0, 2] < 0.9
    assert sim.control_dt == pytest.approx(0.02)


def test_torso_push_moves_only_pushed_env(scene):
    sim = BatchedSim(scene, 2)
    u = np.broadcast_to(compensated_targets(scene, scene.robot.default_vector()), (2, scene.num_joints))
    sim.set_torso_wrench(np.array([[80.0, 0, 0]]), env_ids=[1])
    for _ in range(10):  # 0.2 s
        sim.step(u)
    sim.clear_wrenches()
    v = sim.base_lin_vel_world
    assert v[1, 0] > 0.1 and abs(v[0, 0]) < 0.01


def test_randomizer_writes_per_env_parameters(scene):
    sim = BatchedSim(scene, 4, max_action_delay=3)
    rnd = Randomizer(
        sim,
        DomainRandomization(
            link_mass_scale=(0.8, 1.2),
            friction=(0.4, 1.0),
            kp_scale=(0.7, 1.3),
            torso_payload_kg=(1, 3),
            action_delay_steps=(1, 3),
            actuation_offset_rad=0.05,
        ),
        np.random.default_rng(0),
    )
    p = rnd.apply()
    mass = sim.expand("body_mass")
    assert not np.allclose(mass[0], mass[1])
    assert np.all((p["action_delay"] >= 1) & (p["action_delay"] <= 3))
    gain = sim.expand("actuator_gainprm")[:, :, 0]
    np.testing.assert_allclose(gain / scene.model.actuator_gainprm[:, 0], p["kp_scale"])
    before = sim.qpos.copy()
    u = np.broadcast_to(compensated_targets(scene, scene.robot.default_vector()), (4, scene.num_joints))
    for _ in range(20):
        sim.step(u)
    assert not np.allclose(sim.qpos[0] - before[0], sim.qpos[1] - before[1])
    with pytest.raises(ConfigError):
        DomainRandomization(friction=(1.0, 0.5)).validate()


def test_delay_line():
    d = DelayLine(2, 1, 3)
    d.reset(np.arange(2), np.zeros((2, 1)))
    d.set_delays(np.array([0, 2]))
    outs = []
    for t in range(1, 5):
        d.push(np.full((2, 1), float(t)))
        outs.append(d.get()[:, 0].tolist())
    assert outs == [[1, 0], [2, 0], [3, 1], [4, 2]]
    with pytest.raises(ValueError):
        d.set_delays(np.array([4, 0]))


def test_bad_env_count(scene):
    with pytest.raises(ConfigError, match="num_envs"):
        BatchedSim(scene, -1)


def test_quaternion_helpers():
    yaw = 0.7
    q = np.array([[np.cos(yaw / 2), 0, 0, np.sin(yaw / 2)]])
    assert yaw_of(q)[0] == pytest.approx(yaw)
    np.testing.assert_allclose(quat_to_mat(q)[0] @ [1, 0, 0], [np.cos(yaw), np.sin(yaw), 0], atol=1e-12)


def test_scene_with_every_prop_renders():
    from wbvla_cli.sim.render import CameraRenderer

    props = tuple(Prop(k, pos=(1.0 + 0.9 * i, 0.3 * (-1) ** i)) for i, k in enumerate(PROP_KINDS))
    scene = build_scene(robots.get("x2"), SceneSpec(props=props))
    sim = BatchedSim(scene, 1)
    for _ in range(25):
        sim.step(np.broadcast_to(scene.robot.default_vector(), (1, scene.num_joints)))
    for k in PROP_KINDS:
        assert any(scene.model.body(b).name.startswith(k) for b in range(scene.model.nbody))
    with CameraRenderer(scene.model, 64, 48) as r:
        img = r.render(sim.env_data(0))
    assert img.shape == (48, 64, 3) and img.std() > 5
    with pytest.raises(ConfigError, match="unknown prop"):
        build_scene(robots.get("x2"), SceneSpec(props=(Prop("sofa"),)))
