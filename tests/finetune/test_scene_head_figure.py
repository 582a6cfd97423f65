"""examples/scene_head_figure.py: a --scene-weight policy's estimate of the scene pose beside the recorded one,
per task, as a PNG and a JSON line; a policy without the head is one line and exit 2."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np

from tests.conftest import finetune_run

SCRIPT = Path(__file__).resolve().parents[2] / "examples" / "scene_head_figure.py"


def test_the_figure_compares_the_estimate_with_the_recording(demo_store, lora_run, tmp_path):
    run = finetune_run(tmp_path, "--vla", "none", "--data", str(demo_store), "--width", "32", "--depth", "1",
                       "--heads", "2", "--scene-weight", "1")  # fmt: skip
    out = tmp_path / "fig" / "scene.png"
    p = subprocess.run([sys.executable, str(SCRIPT), run["run_dir"], str(out), str(demo_store), "--split", "train"],
                       capture_output=True, text=True, timeout=300)  # fmt: skip
    assert p.returncode == 0, p.stderr
    res = json.loads(p.stdout)
    err = res["tasks"]["cart-pushing"]
    assert all(np.isfinite(err[k]) and err[k] >= 0 for k in ("x_m", "y_m", "yaw_rad"))
    assert err["x_m"] > 0  # eight steps of training: an estimate, not the recording
    assert out.is_file() and out.read_bytes()[:4] == b"\x89PNG"
    assert not list(out.parent.glob("*.tmp.png"))
    bad = subprocess.run([sys.executable, str(SCRIPT), lora_run["run_dir"], str(tmp_path / "no.png"),
                          str(demo_store), "--split", "train"], capture_output=True, text=True, timeout=300)  # fmt: skip
    assert bad.returncode == 2 and "no scene head" in bad.stderr
    assert len(bad.stderr.strip().splitlines()) == 1 and not (tmp_path / "no.png").exists()


def test_the_closed_loop_rows_follow_the_policy_through_an_episode(demo_store, tmp_path):
    """--episode TASK:EP: the policy drives that episode and each row is its head's estimate per tick beside
    what the simulator measures then; a malformed episode and stores given with it are one line and exit 2."""
    run = finetune_run(tmp_path, "--vla", "none", "--data", str(demo_store), "--width", "32", "--depth", "1",
                       "--heads", "2", "--scene-weight", "1")  # fmt: skip
    out = tmp_path / "loop.png"
    env = {k: v for k, v in os.environ.items() if k != "MUJOCO_GL"}  # the script picks offscreen GL itself
    p = subprocess.run([sys.executable, str(SCRIPT), run["run_dir"], str(out), "--episode", "cart-pushing:0"],
                       capture_output=True, text=True, timeout=600, env=env)  # fmt: skip
    assert p.returncode == 0, p.stderr
    res = json.loads(p.stdout)
    assert res["split"] == "closed loop" and set(res["tasks"]) == {"cart-pushing:0"}
    assert res["tasks"]["cart-pushing:0"]["x_m"] > 0 and out.read_bytes()[:4] == b"\x89PNG"
    for extra in (["--episode", "cart-pushing"], ["--episode", "cart-pushing:0", str(demo_store)]):
        bad = subprocess.run([sys.executable, str(SCRIPT), run["run_dir"], str(tmp_path / "no.png"), *extra],
                             capture_output=True, text=True, timeout=300)  # fmt: skip
        assert bad.returncode == 2 and len(bad.stderr.strip().splitlines()) == 1, bad.stderr
    assert not (tmp_path / "no.png").exists()
