"""End-to-end `wbvla train-lmo` runs through the real CLI, export agreement, and bad input."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import h5py
import numpy as np
import pytest
import torch

from tests.conftest import assert_one_line_error, run_cli, run_cli_here

pytestmark = pytest.mark.slow


def _train(tmp_path, *extra, name="t"):
    proc = run_cli("train-lmo", "--iterations", "2", "--num-envs", "64", "--threads", "1", "--json",
                   "--runs-root", str(tmp_path), "--name", name, *extra)  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-3000:]
    lines = proc.stdout.strip().splitlines()
    assert len(lines) == 1, proc.stdout
    return json.loads(lines[0])


def _check_run(out, robot, controller, stages=(1,)):
    run = Path(out["run_dir"])
    assert (run / "COMPLETE").is_file()
    for f in ("policy.onnx", "policy.pt", "policy.json", "curves.png", "summary.json", "metrics.jsonl"):
        assert (run / f).is_file(), f
    for s in stages:
        assert (run / f"stage{s}" / "model.pt").is_file()
        assert any((run / f"stage{s}" / "tensorboard").rglob("events.out.tfevents.*"))
        assert not (run / f"stage{s}" / "checkpoint.pt").exists()
    assert not list(run.rglob(".tmp-*"))
    side = json.loads((run / "policy.json").read_text())
    assert side["robot"] == robot and side["controller"] == controller and side["stage"] == max(stages)
    assert side["control_rate_hz"] == pytest.approx(50.0)
    assert side["observation"]["dim"] == side["observation"]["frame_dim"] * side["observation"]["history"]
    assert sum(f["size"] for f in side["observation"]["frame"]) == side["observation"]["frame_dim"]
    assert len(side["action"]["joints"]) == side["action"]["dim"] == 12
    assert set(side["pd_gains"]) == set(side["joint_order"]) == set(side["default_pose"])
    rows = [json.loads(x) for x in (run / "metrics.jsonl").read_text().splitlines()]
    assert [r["step"] for r in rows] == list(range(1, 2 * len(stages) + 1))
    assert out["env_steps"] == 2 * 64 * 24 * len(stages)
    return run, side


def test_train_lmo_x2_produces_a_complete_run_with_an_exported_policy(tmp_path):
    out = _train(tmp_path)
    run, side = _check_run(out, "x2", "lmo")
    assert side["command_space"]["mode"] == "discrete"
    assert side["command_space"]["fields"] == ["s_x", "s_y", "s_psi", "h_star"]
    from wbvla_cli.lmo.export import ExportedPolicy

    pol = ExportedPolicy(run)
    a = pol.act(np.zeros((3, pol.obs_dim), dtype=np.float32))
    assert a.shape == (3, 12) and np.isfinite(a).all()
    m = json.loads((run / "manifest.json").read_text())
    assert m["kind"] == "lmo" and m["stage"] == "train-lmo"


def test_train_velocity_baseline(tmp_path):
    out = _train(tmp_path, "--controller", "velocity")
    _, side = _check_run(out, "x2", "velocity")
    assert side["command_space"]["mode"] == "velocity"
    assert side["command_space"]["fields"] == ["v_x", "v_y", "w_z", "h_star"]


@pytest.mark.g1
def test_train_lmo_g1(tmp_path):
    from wbvla_cli.robots import g1

    if not g1.available():
        pytest.skip("needs the wbvla[g1] extra")
    out = _train(tmp_path, "--robot", "g1")
    _check_run(out, "g1", "lmo")


def test_stages_chain_and_init(tmp_path):
    out = _train(tmp_path, "--stages", "1,2", "--arm-motion", str(_clip_file(tmp_path)))
    run, side = _check_run(out, "x2", "lmo", stages=(1, 2))
    s1 = torch.load(run / "stage1" / "model.pt", weights_only=True)
    s2 = torch.load(run / "stage2" / "model.pt", weights_only=True)
    # stage 2 starts from stage 1: its weights moved only by two PPO updates
    w1 = s1["actor_state_dict"]["mlp.0.weight"]
    w2 = s2["actor_state_dict"]["mlp.0.weight"]
    assert (w2 - w1).abs().max() < 0.05 and not torch.equal(w1, w2)
    # a separate stage-2 run initialised from it
    out2 = _train(tmp_path, "--stage", "2", "--init", str(run), name="s2")
    _check_run(out2, "x2", "lmo", stages=(2,))
    # --init of another controller or robot is refused
    bad = run_cli_here(
        "train-lmo",
        "--controller",
        "velocity",
        "--stage",
        "2",
        "--init",
        str(run),
        "--runs-root",
        str(tmp_path),
    )
    assert_one_line_error(bad, "controller 'lmo'")
    bad = run_cli_here("train-lmo", "--stage", "2", "--runs-root", str(tmp_path))
    assert_one_line_error(bad, "--init")


def _clip_file(tmp_path, width=14, nan=False):
    p = tmp_path / f"clips_{width}_{int(nan)}.h5"
    pos = np.tile(np.linspace(-0.3, 0.3, 60)[:, None], (1, width))
    if nan:
        pos[10, 3] = np.nan
    with h5py.File(p, "w") as h:
        h.create_dataset("state/joint/position", data=pos)
    return p


def test_export_agrees_with_the_training_policy(tmp_path):
    import onnxruntime as ort

    from wbvla_cli.lmo.config import PPOConfig, TrainLmoConfig
    from wbvla_cli.lmo.env import LmoEnv
    from wbvla_cli.lmo.export import export_policy
    from wbvla_cli.lmo.train import make_runner

    env = LmoEnv(TrainLmoConfig(num_envs=4, threads=1).env_config(1))
    runner, _ = make_runner(env, PPOConfig(), tmp_path / "tb", lambda *a: None, "cpu")
    # give the normaliser non-trivial statistics from a few steps of random actions
    pol = runner.alg.get_policy()
    for _ in range(20):
        obs, *_ = env.step(torch.randn(4, env.num_actions) * 0.5)
        pol.update_normalization(obs)
    paths = export_policy(runner, env, tmp_path / "exp", "lmo", 1)
    norm = pol.obs_normalizer
    x = norm.mean + norm.std * torch.randn(64, env.frame_dim * env.cfg.history) * 3
    with torch.inference_mode():
        ref = pol({"policy": x}).numpy()
    sess = ort.InferenceSession(str(paths["onnx"]), providers=["CPUExecutionProvider"])
    onnx_out = sess.run(None, {"obs": x.numpy()})[0]
    jit = torch.jit.load(str(paths["torchscript"]))
    with torch.inference_mode():
        jit_out = jit(x).numpy()
    np.testing.assert_allclose(onnx_out, ref, rtol=0, atol=1e-5)
    np.testing.assert_allclose(jit_out, ref, rtol=0, atol=1e-5)


def test_bad_input_is_one_line_and_leaves_no_run(tmp_path):
    root = tmp_path / "runs"
    p = run_cli_here("train-lmo", "--controller", "lmo-no-dirr", "--runs-root", str(root))
    assert_one_line_error(p, "unknown controller", "lmo-no-dir")
    cfg = tmp_path / "c.yaml"
    cfg.write_text("stage1:\n  reward_weights:\n    track_lin_xx: 1.0\n")
    p = run_cli_here("train-lmo", "--config", str(cfg), "--runs-root", str(root))
    assert_one_line_error(p, "unknown reward term", "track_lin_x")
    p = run_cli_here(
        "train-lmo", "--arm-motion", str(_clip_file(tmp_path, width=12)), "--runs-root", str(root)
    )
    assert_one_line_error(p, "12 joints")
    p = run_cli_here(
        "train-lmo", "--arm-motion", str(_clip_file(tmp_path, nan=True)), "--runs-root", str(root)
    )
    assert_one_line_error(p, "NaN")
    p = run_cli_here(
        "train-lmo", "--controller", "lmo-no-stage2", "--stages", "1,2", "--runs-root", str(root)
    )
    assert_one_line_error(p, "no stage 2")
    p = run_cli_here("train-lmo", "--init", str(tmp_path), "--runs-root", str(root))
    assert_one_line_error(p, "not a wbvla run directory")
    assert not root.exists() or not any(root.rglob("manifest.json"))


def test_kill_and_resume_continues_from_the_checkpoint(tmp_path):
    root = tmp_path / "runs"
    cmd = [sys.executable, "-m", "wbvla_cli", "train-lmo", "--iterations", "16", "--num-envs", "32", "--threads", "1",
           "--checkpoint-every", "3", "--runs-root", str(root), "--name", "k", "--quiet"]  # fmt: skip
    proc = subprocess.Popen(
        cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env={**os.environ, "MUJOCO_GL": "egl"}
    )
    try:
        deadline = time.time() + 120
        ck = None
        while time.time() < deadline:
            found = list(root.glob("train-lmo/*/stage1/checkpoint.pt"))
            if found:
                ck = found[0]
                break
            time.sleep(0.1)
        assert ck is not None, "no checkpoint appeared"
        time.sleep(0.3)
        proc.send_signal(signal.SIGKILL)
        proc.wait(30)
    finally:
        if proc.poll() is None:
            proc.kill()
    run = ck.parents[1]
    assert not (run / "COMPLETE").exists()
    done_before = torch.load(ck, weights_only=True)["iter"]
    assert done_before >= 3 and done_before % 3 == 0
    p = run_cli("train-lmo", "--resume", str(run), "--json")
    assert p.returncode == 0, p.stderr[-2000:]
    out = json.loads(p.stdout)
    assert (run / "COMPLETE").is_file()
    steps = [json.loads(x)["step"] for x in (run / "metrics.jsonl").read_text().splitlines()]
    assert steps == list(range(1, 17))  # no iteration lost or repeated
    assert out["env_steps"] == 16 * 32 * 24
    # the stage's times cover both sittings: every iteration's collection, not only the resumed ones
    rows = [json.loads(x) for x in (run / "metrics.jsonl").read_text().splitlines()]
    stage = json.loads((run / "stage1" / "stage_summary.json").read_text())
    assert stage["resumed_at_iteration"] == done_before
    assert stage["collect_s"] == pytest.approx(sum(r["collect_s"] for r in rows), rel=1e-6)
    assert stage["wall_s"] >= sum(r["collect_s"] + r["learn_s"] for r in rows)
    p = run_cli_here("train-lmo", "--resume", str(run))
    assert_one_line_error(p, "already complete")


def test_init_checks_stage_robot_and_controller(tmp_path):
    from wbvla_cli.errors import RunError
    from wbvla_cli.lmo.config import TrainLmoConfig
    from wbvla_cli.lmo.stage import TrainLmoStage
    from wbvla_cli.lmo.train import check_init
    from wbvla_cli.runs import Run, RunInfo

    sim_run = Run.create(tmp_path, "sim", "not-lmo", {"robot": "x2"})
    sim_run.finish({})
    with pytest.raises(RunError, match="--init .* is a 'sim' run; expected a 'train-lmo' run"):
        TrainLmoStage().check(TrainLmoConfig(stages=(2,), init=str(sim_run.path)))
    cfg = TrainLmoConfig(stages=(2,), init="elsewhere")
    for manifest, config, fragment in (
        ({"stage": "train-lmo"}, {"robot": "g1", "controller": "lmo"}, "robot 'g1'"),
        ({"stage": "train-lmo"}, {"robot": "x2", "controller": "velocity"}, "controller 'velocity'"),
        ({"stage": "train-lmo"}, {"robot": "x2", "controller": "lmo", "stages": [1]}, "no stage1/model.pt"),
    ):
        with pytest.raises(RunError, match=fragment):
            check_init(RunInfo(tmp_path, manifest, config, True), cfg)


def test_arm_motion_command_writes_a_readable_library(tmp_path):
    from wbvla_cli.lmo.arm_motion import read_clip_file

    out = tmp_path / "clips.h5"
    p = run_cli("arm-motion", "--out", str(out), "--json")
    assert p.returncode == 0, p.stderr
    info = json.loads(p.stdout)
    lib = read_clip_file(out)
    assert info["clips"] == len(lib.clips) == 20 and info["frames"] == lib.frames and lib.width == 14
    p = run_cli_here("arm-motion", "--out", str(tmp_path / "missing" / "x.h5"))
    assert_one_line_error(p, "does not exist")


def test_arm_motion_from_demos_resamples_the_measured_arm_trajectories(demo_store, loco_store, tmp_path):
    """`arm-motion --from-demos`: one clip per demonstration, the stored 10 Hz `arm_joints` at 30 Hz (every third
    frame the stored one), readable by train-lmo's reader; a store without task demonstrations is refused."""
    from wbvla_cli.data.store import ClipStore
    from wbvla_cli.lmo.arm_motion import read_clip_file

    out = tmp_path / "tasks.h5"
    p = run_cli(
        "arm-motion", "--from-demos", str(demo_store), "--per-store", "2", "--out", str(out), "--json"
    )
    assert p.returncode == 0, p.stderr
    lib = read_clip_file(out)
    assert json.loads(p.stdout)["clips"] == len(lib.clips) == 2 and lib.fps == pytest.approx(30.0)
    with ClipStore(demo_store) as st:
        idx = [i for i, c in enumerate(st.clips) if c.domain == "task"][:2]
        for clip, ci in zip(lib.clips, idx, strict=True):
            q = np.asarray(st.per_frame(ci, "arm_joints"), np.float64)
            assert len(clip) == 3 * (len(q) - 1) + 1
            np.testing.assert_allclose(clip[::3], q, atol=1e-9)
            assert np.abs(np.diff(q, axis=0)).max() > 0.01  # the arms moved: a real trajectory, not a pose
    p = run_cli_here("arm-motion", "--from-demos", str(loco_store), "--out", str(tmp_path / "x.h5"))
    assert_one_line_error(p, "no task demonstrations")
    assert not (tmp_path / "x.h5").exists()


def _two_rank_iteration(rank: int, port: int, out_dir: str) -> None:
    """One PPO iteration on each of two gloo ranks with different environments; each rank saves its actor."""
    import torch.distributed as tdist

    from wbvla_cli.lmo.config import TrainLmoConfig
    from wbvla_cli.lmo.env import LmoEnv
    from wbvla_cli.lmo.train import make_runner
    from wbvla_cli.training.distributed import DistContext

    os.environ.update(MASTER_ADDR="127.0.0.1", MASTER_PORT=str(port))
    tdist.init_process_group("gloo", rank=rank, world_size=2)
    torch.set_num_threads(1)
    cfg = TrainLmoConfig(num_envs=16, threads=1, stages=(1,), seed=rank)
    env = LmoEnv(cfg.env_config(1))
    torch.manual_seed(100 + rank)  # different initial weights: rank 0's must win (broadcast at start)
    runner, _ = make_runner(env, cfg.ppo, Path(out_dir) / f"tb{rank}", lambda *a: None, "cpu",
                            DistContext(rank=rank, world=2))  # fmt: skip
    w0 = next(p for p in runner.alg.get_policy().parameters() if p.ndim == 2).detach().clone()
    runner.learn(1)
    torch.save(w0, f"{out_dir}/init{rank}.pt")
    torch.save(
        {k: v.clone() for k, v in runner.alg.get_policy().state_dict().items()}, f"{out_dir}/actor{rank}.pt"
    )
    tdist.destroy_process_group()


def test_ppo_under_two_processes_keeps_the_ranks_in_step(tmp_path):
    """rsl-rl's multi-GPU path on gloo: after an iteration on different environments both ranks hold the same
    actor (parameters broadcast from rank 0, gradients averaged), and it moved from where it started."""
    import torch.multiprocessing as tmp

    tmp.start_processes(_two_rank_iteration, args=(29541, str(tmp_path)), nprocs=2, start_method="spawn")
    a0 = torch.load(tmp_path / "actor0.pt", weights_only=True)
    a1 = torch.load(tmp_path / "actor1.pt", weights_only=True)
    assert set(a0) == set(a1)
    i0, i1 = (torch.load(tmp_path / f"init{r}.pt", weights_only=True) for r in (0, 1))
    assert not torch.equal(i0, i1)  # the ranks started apart
    for k in a0:
        if "normalizer" in k:  # each rank's running observation statistics are its own after the broadcast
            continue
        torch.testing.assert_close(a0[k], a1[k], msg=k)


def test_train_lmo_under_torchrun_with_two_processes(tmp_path):
    """`torchrun --nproc_per_node 2 -m wbvla_cli train-lmo`: one run, rank 0 writes it, the batch is both ranks'."""
    env = {**os.environ, "MUJOCO_GL": "egl", "OMP_NUM_THREADS": "1"}
    p = subprocess.run([sys.executable, "-m", "torch.distributed.run", "--nproc_per_node", "2", "--master_port",
                        "29543", "-m", "wbvla_cli", "train-lmo", "--iterations", "2", "--num-envs", "32", "--threads",
                        "1", "--json", "--quiet", "--runs-root", str(tmp_path), "--name", "ddp"],
                       env=env, capture_output=True, text=True, timeout=600)  # fmt: skip
    assert p.returncode == 0, p.stderr[-3000:]
    out = json.loads([ln for ln in p.stdout.splitlines() if ln.startswith("{")][0])
    assert out["processes"] == 2 and out["env_steps"] == 2 * 32 * 24 * 2
    runs = list((tmp_path / "train-lmo").iterdir())
    assert len(runs) == 1 and (runs[0] / "COMPLETE").is_file() and (runs[0] / "policy.onnx").is_file()
    rows = [json.loads(x) for x in (runs[0] / "metrics.jsonl").read_text().splitlines()]
    assert [r["step"] for r in rows] == [1, 2]  # rank 0 logs each iteration once
