"""The MuJoCo Warp backend (Warp's CPU device here): the same physics as the C backend over a short rollout,
the shipped controller (exported from C-backend training) runs the accuracy protocol on it through the CLI with
the same result, and what Warp cannot do is refused in one line."""

from __future__ import annotations

import json
import os

import numpy as np
import pytest

os.environ.setdefault("CUDA_VISIBLE_DEVICES", "")  # Warp would grab a visible GPU even for its CPU device
pytest.importorskip("mujoco_warp", reason="MuJoCo Warp is not installed (pip install 'wbvla[warp]')")

from tests.conftest import assert_one_line_error, run_cli, run_cli_here  # noqa: E402
from wbvla_cli.errors import ConfigError  # noqa: E402
from wbvla_cli.robots import registry  # noqa: E402
from wbvla_cli.sim.batched import BatchedSim  # noqa: E402
from wbvla_cli.sim.scene import build_scene  # noqa: E402
from wbvla_cli.sim.warp_backend import WarpSim  # noqa: E402

# float32 kernels against float64 C: measured below 1e-6 rad/m over 400 physics steps of a falling robot
TOL = 1e-4


@pytest.fixture(scope="module")
def sims():
    scene = build_scene(registry.get("x2"))
    c, w = BatchedSim(scene, 3), WarpSim(scene, 3, device="cpu")
    return scene, c, w


def test_warp_and_c_backends_agree_over_a_short_rollout(sims):
    scene, c, w = sims
    rng = np.random.default_rng(0)
    q = np.tile(c.standing_qpos(), (3, 1))
    q[:, scene.qpos_adr] += rng.normal(0, 0.05, (3, scene.num_joints))
    c.reset(qpos=q)
    w.reset(qpos=q)
    np.testing.assert_allclose(w.base_pos, c.base_pos, atol=1e-6)
    force = np.array([[60.0, 0, 0], [0, -60.0, 0], [0, 0, 0]])
    for k in range(50):  # 1 s: targets that move, a push for the first 0.2 s, the robot sags and stumbles
        targets = c.default_targets + 0.2 * np.sin(0.2 * k + np.arange(scene.num_joints))
        if k == 0:
            c.set_torso_wrench(force, np.array([[0, 0, 5.0]] * 3))
            w.set_torso_wrench(force, np.array([[0, 0, 5.0]] * 3))
        if k == 10:
            c.clear_wrenches()
            w.clear_wrenches()
        c.step(np.tile(targets, (3, 1)))
        w.step(np.tile(targets, (3, 1)))
    moved = np.abs(c.qpos - q).max()
    assert moved > 0.1  # the rollout did something
    np.testing.assert_allclose(w.qpos, c.qpos, atol=TOL)
    np.testing.assert_allclose(w.qvel, c.qvel, atol=100 * TOL)
    np.testing.assert_allclose(w.com, c.com, atol=TOL)
    np.testing.assert_allclose(w.foot_pos, c.foot_pos, atol=TOL)
    assert np.array_equal(w.foot_contact, c.foot_contact)
    np.testing.assert_allclose(w.time, c.time, atol=1e-5)  # float32 time
    # state round trip and per-env reset
    s = w.get_state([1])
    w.reset([1])
    assert np.abs(w.qpos[1] - w.standing_qpos()).max() < 1e-6
    w.set_state(s, [1])
    np.testing.assert_allclose(w.qpos[1], c.qpos[1], atol=TOL)


def test_warp_refuses_what_it_cannot_do_in_one_line(sims):
    _, _, w = sims
    with pytest.raises(ConfigError, match="no native actuator delay"):
        w.set_action_lag(np.zeros(3, dtype=int))
    with pytest.raises(ConfigError, match="per-env model field 'geom_friction'"):
        w.expand("geom_friction")
    with pytest.raises(ConfigError, match="every world together"):
        w.step(np.zeros((1, w.nj)), env_ids=[0])
    assert_one_line_error(
        run_cli_here("eval-sim", "--metric", "tasks", "--policy", "scripted", "--backend", "warp"),
        "task suite",
    )
    assert_one_line_error(run_cli_here("eval-sim", "--backend", "physx"), "mujoco or warp")


def test_the_shipped_controller_runs_the_accuracy_protocol_on_warp_as_on_c(tmp_path):
    """x2-lmo was trained and exported on the C backend; its ONNX policy runs on Warp through the CLI."""
    cfg = tmp_path / "short.yaml"
    cfg.write_text("accuracy: {warmup_s: 0.5, active_s: 1.0, settle_s: 0.5}\n")
    out = {}
    for backend in ("mujoco", "warp"):
        p = run_cli("eval-sim", "--metric", "accuracy", "--policy", "x2-lmo", "--trials", "1", "--backend", backend,
                    "--config", str(cfg), "--runs-root", str(tmp_path / backend), "--json", "--quiet", timeout=600)  # fmt: skip
        assert p.returncode == 0, p.stderr
        out[backend] = json.loads(p.stdout)
    cells = {b: out[b]["policies"]["x2-lmo"] for b in out}
    for prim, cell in cells["mujoco"].items():
        other = cells["warp"][prim]
        assert other["falls"] == cell["falls"]
        for key in ("pos_err_mean", "yaw_err_mean"):
            if cell.get(key) is not None:
                assert other[key] == pytest.approx(cell[key], abs=0.02), (prim, key)


def test_sim_stands_on_warp_as_on_c(tmp_path):
    """`wbvla sim --backend warp`: the standing demo through the CLI, the same start height and CoM sway as the
    C backend (float32 kernels: within 1e-5 m)."""
    args = ["sim", "--motion", "stand", "--stand-seconds", "1.0", "--no-video", "--json"]
    out = {}
    for backend in ("mujoco", "warp"):
        p = run_cli(*args, "--backend", backend, "--runs-root", str(tmp_path / backend))
        assert p.returncode == 0, p.stderr
        out[backend] = json.loads(p.stdout)
        assert out[backend]["backend"] == backend and out[backend]["falls"] == 0 and out[backend]["stood"]
    for k in ("pelvis_z_start_m", "stand_com_sway_m_max"):
        assert out["warp"][k] == pytest.approx(out["mujoco"][k], abs=1e-5), k
    assert_one_line_error(run_cli_here("sim", "--backend", "warp", "--randomize", "--runs-root", str(tmp_path / "x")),
                          "--randomize")  # fmt: skip
    assert_one_line_error(
        run_cli_here("sim", "--backend", "jax", "--runs-root", str(tmp_path / "x")), "--backend"
    )
