"""The MuJoCo Warp backend (Warp's CPU device here): the same physics as the C backend over a short rollout,
the shipped controller (exported from C-backend training) runs the accuracy protocol on it through the CLI with
the same result, and what Warp cannot do is refused in one line."""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pytest

os.environ.setdefault("CUDA_VISIBLE_DEVICES", "")  # Warp would grab a visible GPU even for its CPU device
pytest.importorskip("mujoco_warp", reason="MuJoCo Warp is not installed (pip install 'wbvla[warp]')")

from tests.conftest import assert_one_line_error, run_cli, run_cli_here  # noqa: E402
from wbvla_cli.errors import ConfigError  # noqa: E402
from wbvla_cli.robots import registry  # noqa: E402
from wbvla_cli.sim.batched import BatchedSim  # noqa: E402
from wbvla_cli.sim.randomization import DomainRandomization, Randomizer  # noqa: E402
from wbvla_cli.sim.scene import SceneSpec, build_scene  # noqa: E402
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


def test_native_action_lag_per_world_as_on_c():
    """MuJoCo's actuator delay (the command applied at t is the one set at t - lag dt) is MuJoCo Warp's own:
    three worlds lagged 0, 3 and 7 physics steps follow the C backend's, and the lag changes the motion."""
    scene = build_scene(registry.get("x2"), SceneSpec(action_history=10))
    c, w = BatchedSim(scene, 3), WarpSim(scene, 3, device="cpu")
    lag = np.array([0, 3, 7])
    for s in (c, w):
        s.set_action_lag(lag)
    for k in range(40):
        targets = np.tile(c.default_targets + 0.3 * np.sin(0.5 * k + np.arange(scene.num_joints)), (3, 1))
        c.step(targets)
        w.step(targets)
    assert np.abs(c.qpos[2] - c.qpos[0]).max() > 0.01  # 7 steps of lag are not 0
    np.testing.assert_allclose(w.qpos, c.qpos, atol=TOL)
    w.reset([1])  # the history refills with the reset targets: a reset world stands as a fresh one
    w.step(np.tile(w.default_targets, (3, 1)))
    fresh = WarpSim(scene, 1, device="cpu")
    fresh.set_action_lag(lag[1:2])
    fresh.step(fresh.default_targets[None])
    np.testing.assert_allclose(w.qpos[1], fresh.qpos[0], atol=1e-6)
    with pytest.raises(ValueError, match="action lag"):
        w.set_action_lag(np.array([9, 0, 0]))


def test_randomisation_hooks_are_per_world_model_arrays_as_on_c():
    """sim/randomization.py's Randomizer on both backends from the same seed: the same per-world masses, COM
    offsets, friction, restitution and gains, the same constants derived from them, the same rollout."""
    scene = build_scene(registry.get("x2"))
    c, w = BatchedSim(scene, 3, max_action_delay=2), WarpSim(scene, 3, device="cpu", max_action_delay=2)
    dr = DomainRandomization(link_mass_scale=(0.8, 1.2), torso_payload_kg=(0, 5), com_offset_m=0.03,
                             friction=(0.4, 1.2), restitution=(0, 0.5), kp_scale=(0.8, 1.2), kd_scale=(0.8, 1.2),
                             actuation_offset_rad=0.02, action_delay_steps=(0, 2))  # fmt: skip
    for s in (c, w):
        Randomizer(s, dr, np.random.default_rng(3)).apply()
    for field in ("body_subtreemass", "body_invweight0", "dof_invweight0", "actuator_acc0"):
        cv = c.expand(field)
        wv = w.tensor_model(field).cpu().numpy().reshape(cv.shape)
        assert np.abs(cv[1] - cv[0]).max() > 1e-3  # the worlds differ
        np.testing.assert_allclose(wv, cv, rtol=1e-3, atol=1e-4)
    for k in range(40):
        targets = np.tile(c.default_targets + 0.2 * np.sin(0.3 * k + np.arange(scene.num_joints)), (3, 1))
        c.step(targets)
        w.step(targets)
    assert np.abs(c.qpos[1] - c.qpos[0]).max() > 0.01
    np.testing.assert_allclose(w.qpos, c.qpos, atol=TOL)
    # a velocity kick (Stage I's pushes) lands the same on both
    dv = np.array([[0.5, 0.0, 0.0], [0.0, -0.5, 0.0]])
    for s in (c, w):
        s.kick_base(dv, [0, 2])
    np.testing.assert_allclose(w.base_lin_vel_world, c.base_lin_vel_world, atol=100 * TOL)
    for _ in range(5):
        c.step(targets)
        w.step(targets)
    np.testing.assert_allclose(w.qpos, c.qpos, atol=TOL)


def test_the_lmo_training_environment_runs_on_warp_as_on_c():
    """LmoEnv of the reference Stage II recipe (randomised masses and gains, action and sensor lags, torso
    pushes, arm replay) on both backends, its arithmetic in torch on each (Warp's: on its device; the C
    backend's: CPU tensors on the simulator's memory, the same torch draws): the same observations, rewards and
    resets over 110 steps with falls.
    (Past that, these seeds reach a foot stamped 3 cm into the floor by random 0.5 rad targets, where float32
    and float64 box-plane contacts part: measured at step 121.)"""
    import dataclasses

    import torch
    import yaml

    from wbvla_cli.config import build
    from wbvla_cli.lmo.config import TrainLmoConfig
    from wbvla_cli.lmo.env import LmoEnv

    raw = yaml.safe_load(
        (Path(__file__).parents[2] / "examples" / "train_lmo_reference_hold.yaml").read_text()
    )
    cfg = build(TrainLmoConfig, {**raw, "num_envs": 4, "threads": 1, "init": "unused"}).env_config(2)
    envs = [
        LmoEnv(dataclasses.replace(cfg, backend=b, sim_device="cpu", arrays="torch"))
        for b in ("mujoco", "warp")
    ]
    g = torch.Generator().manual_seed(0)
    falls = 0
    for k in range(110):
        a = (0.3 if k < 40 else 2.0) * torch.randn(4, envs[0].num_actions, generator=g)  # then it falls
        (oc, rc, dc, _), (ow, rw, dw, _) = (e.step(a) for e in envs)
        assert torch.equal(dc, dw), k
        falls += int(dc.sum())
        assert (oc["policy"] - ow["policy"]).abs().max() < 1e-3, k
        assert (rc - rw).abs().max() < 1e-3, k
    assert falls > 0 and rc.abs().sum() > 0


def test_the_warp_training_environment_keeps_its_rollout_on_the_device(monkeypatch):
    """On warp the environment's arithmetic is torch on the simulator's device: with every host read of the
    simulation state disabled (WarpSim's numpy views and its host copy of the failure flags raise), 60 steps of
    the Stage II reference recipe with falls and resets run, and observations, rewards, dones and time-outs come
    back as tensors on the simulator's device. (What crosses at a reset is the randomised model: its draws are
    made on the host and sent with set_const, and the reset envs' indices go to the host for that.)"""
    import dataclasses

    import torch
    import yaml

    from wbvla_cli.config import build
    from wbvla_cli.lmo.config import TrainLmoConfig
    from wbvla_cli.lmo.env import LmoEnv

    raw = yaml.safe_load(
        (Path(__file__).parents[2] / "examples" / "train_lmo_reference_hold.yaml").read_text()
    )
    cfg = build(TrainLmoConfig, {**raw, "num_envs": 4, "threads": 1, "init": "unused"}).env_config(2)
    env = LmoEnv(dataclasses.replace(cfg, backend="warp", sim_device="cpu"))
    assert not env.A.is_numpy and env.device == str(env.sim.tensor("qpos").device)

    def host_read(*_a, **_k):
        raise AssertionError("the rollout read simulation state on the host")

    monkeypatch.setattr(WarpSim, "_np", host_read)
    monkeypatch.setattr(WarpSim, "failed", property(host_read))
    g = torch.Generator().manual_seed(0)
    resets = 0
    for k in range(60):
        obs, rew, done, extras = env.step(
            (0.3 if k < 20 else 2.0) * torch.randn(4, env.num_actions, generator=g)
        )
        for t in (obs["policy"], obs["privileged"], rew, done, extras["time_outs"]):
            assert isinstance(t, torch.Tensor) and str(t.device) == env.device
        assert torch.isfinite(obs["policy"]).all() and torch.isfinite(rew).all()
        resets += int(done.sum())
    assert resets > 0


def test_train_lmo_on_warp_exports_a_policy_the_c_backend_runs(tmp_path):
    """`train-lmo --backend warp` through the CLI (two PPO iterations of 8 worlds on Warp's CPU device); its
    ONNX export runs the accuracy protocol on the C backend."""
    p = run_cli("train-lmo", "--stages", "1", "--iterations", "2", "--num-envs", "8", "--threads", "1",
                "--backend", "warp", "--runs-root", str(tmp_path), "--json", "--quiet", timeout=600)  # fmt: skip
    assert p.returncode == 0, p.stderr
    out = json.loads(p.stdout)
    assert out["backend"] == "warp" and out["env_steps"] == 2 * 8 * 24
    cfg = tmp_path / "short.yaml"
    cfg.write_text("accuracy: {warmup_s: 0.5, active_s: 0.5, settle_s: 0.5}\n")
    e = run_cli("eval-sim", "--metric", "accuracy", "--policy", out["run_dir"], "--trials", "1", "--config",
                str(cfg), "--runs-root", str(tmp_path), "--json", "--quiet")  # fmt: skip
    assert e.returncode == 0, e.stderr
    cells = next(iter(json.loads(e.stdout)["policies"].values()))
    assert set(cells) >= {"forward_backward", "left_right", "turning"}


def test_train_lmo_on_warp_under_torchrun_with_two_processes(tmp_path):
    """rsl-rl's multi-GPU path with the warp backend: `torchrun --nproc_per_node 2 -m wbvla_cli train-lmo
    --backend warp` (gloo and Warp's CPU device here; on GPUs each rank takes cuda:LOCAL_RANK and NCCL): one
    complete run, rank 0 writes it, the batch is both ranks' worlds."""
    import subprocess
    import sys

    env = {**os.environ, "MUJOCO_GL": "egl", "OMP_NUM_THREADS": "1", "CUDA_VISIBLE_DEVICES": ""}
    p = subprocess.run([sys.executable, "-m", "torch.distributed.run", "--nproc_per_node", "2", "--master_port",
                        "29547", "-m", "wbvla_cli", "train-lmo", "--stages", "1", "--iterations", "2", "--num-envs",
                        "8", "--backend", "warp", "--json", "--quiet", "--runs-root", str(tmp_path), "--name", "ddp"],
                       env=env, capture_output=True, text=True, timeout=600)  # fmt: skip
    assert p.returncode == 0, p.stderr[-3000:]
    out = json.loads([ln for ln in p.stdout.splitlines() if ln.startswith("{")][0])
    assert out["processes"] == 2 and out["backend"] == "warp" and out["env_steps"] == 2 * 8 * 24 * 2
    runs = list((tmp_path / "train-lmo").iterdir())
    assert len(runs) == 1 and (runs[0] / "COMPLETE").is_file() and (runs[0] / "policy.onnx").is_file()


def test_warp_refuses_what_it_cannot_do_in_one_line(sims):
    _, _, w = sims
    with pytest.raises(ConfigError, match="per world, not 'geom_size'"):
        w.expand("geom_size")
    with pytest.raises(ConfigError, match="every world together"):
        w.step(np.zeros((1, w.nj)), env_ids=[0])
    assert_one_line_error(
        run_cli_here("eval-sim", "--metric", "tasks", "--policy", "scripted", "--backend", "warp"),
        "task suite",
    )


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
    # randomised (masses, friction, gains, offsets, action delay): the same draws, the same stand
    for backend in ("mujoco", "warp"):
        p = run_cli(*args, "--randomize", "--backend", backend, "--runs-root", str(tmp_path / f"r{backend}"))
        assert p.returncode == 0, p.stderr
        out[backend] = json.loads(p.stdout)
    assert out["warp"]["stand_com_sway_m_max"] == pytest.approx(
        out["mujoco"]["stand_com_sway_m_max"], abs=1e-4
    )
    assert_one_line_error(
        run_cli_here("sim", "--backend", "jax", "--runs-root", str(tmp_path / "x")), "--backend"
    )
