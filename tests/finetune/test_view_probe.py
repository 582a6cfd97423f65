"""examples/view_probe.py: a policy's scene head scored on rendered views off the demonstrations' paths,
beside the answer that reads nothing of the view; a policy without the head is one line and a non-zero exit."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

from tests.conftest import finetune_run

SCRIPT = Path(__file__).resolve().parents[2] / "examples" / "view_probe.py"


def test_the_probe_scores_the_head_against_the_mean_answer(demo_store, lora_run, tmp_path):
    run = finetune_run(tmp_path, "--vla", "none", "--data", str(demo_store), "--width", "32", "--depth", "1",
                       "--heads", "2", "--scene-weight", "1")  # fmt: skip
    sheet = tmp_path / "views.png"
    p = subprocess.run([sys.executable, str(SCRIPT), run["run_dir"], str(demo_store), "--views", "5",
                        "--sheet", str(sheet)], capture_output=True, text=True, timeout=300)  # fmt: skip
    assert p.returncode == 0, p.stderr
    res = json.loads(p.stdout)
    cart = res["tasks"]["cart-pushing"]
    assert set(res["tasks"]) == {"cart-pushing"} and res["views_per_task"] == 5
    assert cart["xy_l1_m"] > 0 and cart["mean_answer_xy_l1_m"] > 0 and cart["yaw_l1_rad"] > 0
    assert sheet.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    bad = subprocess.run([sys.executable, str(SCRIPT), lora_run["run_dir"], str(demo_store)],
                         capture_output=True, text=True, timeout=300)  # fmt: skip
    assert bad.returncode != 0 and "has no scene head" in bad.stderr
    assert len(bad.stderr.strip().splitlines()) == 1
