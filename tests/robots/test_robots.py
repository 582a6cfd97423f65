from __future__ import annotations

import numpy as np
import pytest

from tests.conftest import builtin_robots
from wbvla_cli import robots
from wbvla_cli.errors import RobotError
from wbvla_cli.robots import x2
from wbvla_cli.robots.model import compile_robot
from wbvla_cli.robots.posture import compensated_targets, squat_pose
from wbvla_cli.sim.batched import BatchedSim
from wbvla_cli.sim.scene import build_scene

ROBOTS = builtin_robots()


def test_g1_is_tested_where_its_extra_is_installed():
    # CI installs wbvla[g1]; the G1 parametrisations below must not silently disappear there.
    import os

    if os.environ.get("CI"):
        assert "g1" in ROBOTS


@pytest.mark.parametrize("name", ROBOTS)
def test_groups_resolve_in_fixed_order(name):
    spec = robots.get(name)
    m = compile_robot(spec)
    assert m.nu == len(spec.actuated_joints)
    for i, j in enumerate(spec.actuated_joints):  # actuator i drives joint i
        assert m.actuator_trnid[i, 0] == m.joint(j).id
    assert len(spec.legs) == 12 and len(spec.waist) == 1 and len(spec.arms) == 14
    assert spec.actuated_joints[spec.group_slice("arms")] == spec.arms
    assert m.body(spec.pelvis).id > 0 and m.site(spec.imu_site).id >= 0
    assert m.camera(spec.head_camera.name).id >= 0
    for j in spec.locked_joints:
        with pytest.raises(KeyError):
            m.joint(j)
    kp, _, tl = spec.gain_vectors()
    np.testing.assert_allclose(m.actuator_gainprm[:, 0], kp)
    np.testing.assert_allclose(m.actuator_forcerange[:, 1], tl)


def test_x2_layout_and_mass():
    spec = robots.get("x2")
    m = compile_robot(spec)
    mass = m.body_subtreemass[m.body("pelvis").id]
    assert 30 < mass < 40
    assert spec.grippers == ("left_gripper", "right_gripper")
    K = spec.head_camera.intrinsics(640, 480)
    assert K[0, 0] == pytest.approx(615, rel=0.01)  # D435i-like colour intrinsics at 640x480


def _hold(sim, targets, steps):
    tilt, z = [], []
    for _ in range(steps):
        sim.step(np.broadcast_to(targets, (sim.num_envs, sim.nj)))
        tilt.append(np.arccos(np.clip(-sim.projected_gravity[0, 2], -1, 1)))
        z.append(sim.base_pos[0, 2])
    return np.array(tilt), np.array(z)


@pytest.mark.parametrize("name", ROBOTS)
def test_stands_ten_seconds_under_pd(name):
    scene = build_scene(robots.get(name))
    sim = BatchedSim(scene, 1)
    z0 = sim.base_pos[0, 2]
    tilt, z = _hold(sim, compensated_targets(scene, scene.robot.default_vector()), int(10 / sim.control_dt))
    assert tilt.max() < 0.1 and abs(z[-1] - z0) < 0.02
    assert sim.foot_contact[0].all()
    np.testing.assert_allclose(
        sim.foot_force[0, :, 2].sum(), sim.model.body_subtreemass[scene.pelvis_id] * 9.81, rtol=0.03
    )


@pytest.mark.parametrize("name", ROBOTS)
def test_squats_and_rises_without_falling(name):
    scene = build_scene(robots.get(name))
    sim = BatchedSim(scene, 1)
    stand = compensated_targets(scene, scene.robot.default_vector())
    squat = compensated_targets(scene, squat_pose(scene, 0.22))
    _, z_stand = _hold(sim, stand, 50)
    tilts, zs = [], []
    for a in np.concatenate([np.linspace(0, 1, 100), np.ones(100), np.linspace(1, 0, 100), np.zeros(100)]):
        t, z = _hold(sim, (1 - a) * stand + a * squat, 1)
        tilts.append(t[0])
        zs.append(z[0])
    zs = np.array(zs)
    assert z_stand[-1] - zs.min() >= 0.2  # pelvis lowered by at least 0.2 m
    assert max(tilts) < 0.2  # upright throughout
    assert abs(zs[-1] - z_stand[-1]) < 0.02  # and back up


def test_unknown_robot_suggests():
    with pytest.raises(RobotError, match="did you mean 'x2'"):
        robots.get("x3")


def _user_spec(tmp_path, **edits):
    import yaml

    data = {
        "name": "mybot",
        "mjcf": str(x2.mjcf_path()),
        "groups": {"legs": list(robots.get("x2").legs), "waist": ["waist_yaw"], "arms": [], "grippers": []},
        "gains": [{"match": ".*", "kp": 250, "kd": 6, "torque_limit": 150}],
        "default_pose": {
            "left_knee": 0.5,
            "right_knee": 0.5,
            "left_hip_pitch": -0.25,
            "right_hip_pitch": -0.25,
            "left_ankle_pitch": -0.25,
            "right_ankle_pitch": -0.25,
        },
        "feet": ["left_foot", "right_foot"],
        "pelvis": "pelvis",
        "torso": "torso",
        "imu_site": "imu",
        "head_camera": {"name": "head_camera"},
    }
    data.update(edits)
    p = tmp_path / "mybot.yaml"
    p.write_text(yaml.safe_dump(data))
    return p


def test_user_robot_from_spec_file(tmp_path):
    spec = robots.get(str(_user_spec(tmp_path)))
    assert spec.name == "mybot" and spec.arms == ()
    scene = build_scene(spec)
    sim = BatchedSim(scene, 2)
    tilt, _ = _hold(sim, compensated_targets(scene, spec.default_vector()), 100)
    assert tilt.max() < 0.1


def test_user_spec_errors(tmp_path):
    bad_joint = _user_spec(tmp_path, groups={"legs": ["left_knee", "no_such_joint"]}, default_pose={})
    with pytest.raises(RobotError, match="no_such_joint"):
        build_scene(robots.get(str(bad_joint)))
    broken = tmp_path / "broken.xml"
    broken.write_text("<mujoco><worldbody><body><geom type='sphere'/></body></worldbody>")
    with pytest.raises(RobotError, match="does not load"):
        build_scene(robots.get(str(_user_spec(tmp_path, mjcf=str(broken)))))
    with pytest.raises(RobotError, match="unknown key 'fet'"):
        robots.get(str(_user_spec(tmp_path, fet=[])))
    with pytest.raises(RobotError, match="not found"):
        robots.get(str(tmp_path / "missing.yaml"))
