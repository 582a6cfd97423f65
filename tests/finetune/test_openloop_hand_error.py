"""examples/openloop_hand_error.py: a finetuned policy teacher-forced on demonstrations, its arm targets
compared with the recorded ones where it matters for a grasp, at the hands (docs/vla.md)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from tests.conftest import load_example

SCRIPT = Path(__file__).resolve().parents[2] / "examples" / "openloop_hand_error.py"


@pytest.fixture(scope="module")
def script():
    return load_example("openloop_hand_error")


def test_a_left_arm_joint_moves_the_left_hand_alone(script):
    from wbvla_cli.robots import registry

    arms = list(registry.get("x2").arms)
    fk = script.HandKinematics("x2", arms)
    q = np.zeros(len(arms))
    assert np.allclose(fk.error(q, q), 0.0)
    left = next(i for i, j in enumerate(arms) if j.startswith("left") and "shoulder_pitch" in j)
    dq = q.copy()
    dq[left] = 0.2
    e = fk.error(q, dq)
    assert e[0] > 0.02 and e[1] == pytest.approx(0.0, abs=1e-9)


def test_closing_steps_are_the_open_to_closed_switches(script):
    g = np.array([[0, 0], [1, 0], [1, 1], [0, 0], [0, 1]], float)
    assert script.closing_steps(g) == [1, 4]


def test_the_script_measures_a_policy_on_its_demonstrations(lora_run, demo_store, tmp_path):
    out = tmp_path / "hand.json"
    p = subprocess.run([sys.executable, str(SCRIPT), lora_run["run_dir"], str(demo_store), "--clips", "1",
                        "--out", str(out)], capture_output=True, text=True)  # fmt: skip
    assert p.returncode == 0, p.stderr
    res = json.loads(out.read_text())
    row = res["tasks"]["cart-pushing"]
    assert row["clips"] == 1 and np.isfinite(row["mean_m"] + row["p90_m"]).all() and row["mean_m"][0] >= 0.0
    assert row["at_closing_m"] and all(len(e) == 2 for e in row["at_closing_m"])  # the cart's grasp closes
    assert row["moving_labels"] > 0 and 0.0 <= row["flag_recall"] <= 1.0  # the cart is pushed: s_x = +1
    assert 0.0 <= row["false_moves"] <= 1.0


def test_a_store_that_is_not_one_is_one_line(lora_run, tmp_path):
    p = subprocess.run([sys.executable, str(SCRIPT), lora_run["run_dir"], str(tmp_path / "nothing")],
                       capture_output=True, text=True)  # fmt: skip
    assert p.returncode != 0 and p.stderr.strip().count("\n") == 0 and p.stderr.startswith("error:")
