"""`wbvla eval-sim` through the real CLI: the stand policy's known answers, an exported policy beside it, bad input."""

import json
from pathlib import Path

import h5py
import numpy as np
import pytest
import torch

from tests.conftest import assert_one_line_error, run_cli, run_cli_here

pytestmark = pytest.mark.slow


def _eval(tmp_path, *args):
    p = run_cli("eval-sim", "--json", "--runs-root", str(tmp_path), *args)
    assert p.returncode == 0, p.stderr[-3000:]
    lines = p.stdout.strip().splitlines()
    assert len(lines) == 1
    return json.loads(lines[0])


def test_stand_accuracy_gives_the_reference_distance(tmp_path):
    out = _eval(tmp_path, "--metric", "accuracy", "--policy", "stand", "--trials", "2")
    cells = out["policies"]["stand"]
    assert set(cells) == {"forward_backward", "left_right", "turning"}
    for prim in ("forward_backward", "left_right"):
        c = cells[prim]
        assert c["pos_err_mean"] == pytest.approx(1.5, abs=0.03)  # 0.3 m/s x 5 s, within the robot's sway
        assert c["yaw_err_mean"] < 0.02 and c["falls"] == 0 and c["trials"] == 2
        assert set(c) == {"pos_err_mean", "pos_err_std", "yaw_err_mean", "yaw_err_std", "falls", "trials"}
    assert cells["turning"]["yaw_err_mean"] == pytest.approx(1.5, abs=0.02)
    assert cells["turning"]["pos_err_mean"] < 0.03
    run = Path(out["run_dir"])
    for f in ("table.md", "table.csv", "results.json", "trajectories.png", "yaw.png", "COMPLETE"):
        assert (run / f).is_file(), f
    assert "Fwd/Bwd pos err" in (run / "table.md").read_text()
    again = _eval(tmp_path, "--metric", "accuracy", "--policy", "stand", "--trials", "2")
    assert again["policies"] == out["policies"]  # deterministic for a seed


def test_coms_reports_each_posture_with_falls_counted(tmp_path):
    out = _eval(tmp_path, "--metric", "coms", "--policy", "stand", "--trials", "2")
    cells = out["policies"]["stand"]
    assert set(cells) == {"standing", "squatting"}
    for c in cells.values():
        assert c["trials"] == 2 and 0 <= c["falls"] <= 2
        if c["falls"] < 2:
            assert 0 < c["coms_mean"] < 0.5 and 0 <= c["height_err_mean"] < 0.5
        else:
            assert c["coms_mean"] is None and c["height_err_mean"] is None
    res = json.loads((Path(out["run_dir"]) / "results.json").read_text())
    for c in res["policies"]["stand"].values():
        assert len(c["failures"]) == c["falls"]
    assert (Path(out["run_dir"]) / "com_traces.png").is_file()


@pytest.fixture
def trained_run(tiny_lmo_run):
    return tiny_lmo_run


def test_exported_policy_beside_stand_in_one_table(tmp_path, trained_run):
    out = _eval(
        tmp_path, "--metric", "accuracy", "--policy", "stand", "--policy", str(trained_run), "--trials", "2"
    )
    assert set(out["policies"]) == {"stand", "lmo"}
    table = (Path(out["run_dir"]) / "table.md").read_text()
    assert "| stand |" in table and "| lmo |" in table
    out = _eval(tmp_path, "--metric", "coms", "--policy", str(trained_run / "policy.json"), "--trials", "1")
    assert set(out["policies"]) == {"lmo"}


def test_nan_policy_fails_its_trials_without_crashing(tmp_path, trained_run):
    import shutil

    bad = tmp_path / "nan_policy"
    shutil.copytree(trained_run / "stage1", bad, ignore=shutil.ignore_patterns("tensorboard"))
    from wbvla_cli.lmo.config import PPOConfig, TrainLmoConfig
    from wbvla_cli.lmo.env import LmoEnv
    from wbvla_cli.lmo.export import export_policy
    from wbvla_cli.lmo.train import make_runner

    env = LmoEnv(TrainLmoConfig(num_envs=2, threads=1).env_config(1))
    runner, _ = make_runner(env, PPOConfig(), tmp_path / "tb", lambda *a: None, "cpu")
    with torch.no_grad():
        runner.alg.get_policy().mlp[-1].bias.fill_(float("nan"))
    export_policy(runner, env, bad, "lmo", 1)
    out = _eval(tmp_path, "--metric", "accuracy", "--policy", str(bad), "--trials", "2")
    for c in out["policies"]["lmo"].values():
        assert c["falls"] == c["trials"] and c["pos_err_mean"] is None
    res = json.loads((Path(out["run_dir"]) / "results.json").read_text())
    assert "non-finite action" in res["policies"]["lmo"]["turning"]["failures"][0]


def test_bad_input(tmp_path, trained_run):
    root = tmp_path / "runs"
    p = run_cli_here("eval-sim", "--metric", "comz", "--runs-root", str(root))
    assert_one_line_error(p, "unknown metric", "coms")
    p = run_cli_here("eval-sim", "--policy", "stnd", "--runs-root", str(root))
    assert_one_line_error(p, "unknown policy", "stand")
    p = run_cli_here("eval-sim", "--policy", str(tmp_path / "missing"), "--runs-root", str(root))
    assert_one_line_error(p, "not found")
    corrupt = tmp_path / "corrupt"
    corrupt.mkdir()
    (corrupt / "policy.json").write_text("{not json")
    p = run_cli_here("eval-sim", "--policy", str(corrupt), "--runs-root", str(root))
    assert_one_line_error(p, "policy.json")
    broken = tmp_path / "broken"
    broken.mkdir()
    (broken / "policy.json").write_text((trained_run / "policy.json").read_text())
    (broken / "policy.onnx").write_bytes(b"not an onnx file")
    p = run_cli_here("eval-sim", "--policy", str(broken), "--runs-root", str(root))
    assert_one_line_error(p, "policy.onnx")
    p = run_cli_here("eval-sim", "--policy", str(trained_run), "--robot", "g1", "--runs-root", str(root))
    assert_one_line_error(p, "robot 'x2'")
    arm = tmp_path / "arm.h5"
    with h5py.File(arm, "w") as h:
        h.create_dataset("state/joint/position", data=np.zeros((30, 7)))
    p = run_cli_here("eval-sim", "--metric", "coms", "--arm-motion", str(arm), "--runs-root", str(root))
    assert_one_line_error(p, "7 joints")
    assert not root.exists() or not any(root.rglob("manifest.json"))
