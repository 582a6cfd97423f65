"""examples/coms_floor.py: the idealised pendulum's sway under the CoM-sway protocol (docs/model_card_x2.md,
"What the protocol's pushes cost an ideal robot")."""

from __future__ import annotations

import dataclasses
import subprocess
import sys
from pathlib import Path

import pytest

from tests.conftest import load_example

SCRIPT = Path(__file__).resolve().parents[2] / "examples" / "coms_floor.py"


@pytest.fixture(scope="module")
def floor():
    return load_example("coms_floor")


@pytest.fixture(scope="module")
def x2(floor):
    return floor.robot_constants("x2")


def test_the_footprint_and_pendulum_come_from_the_model(x2):
    # the x2's soles straddle the CoM, wider than long, and its CoM stands at pelvis height
    assert 30.0 < x2["mass_kg"] < 40.0
    assert 0.5 < x2["com_height_m"] < 0.9
    assert x2["sole_x_min"] < 0 < x2["sole_x_max"] and x2["sole_y_min"] < 0 < x2["sole_y_max"]
    assert x2["sole_y_max"] - x2["sole_y_min"] > x2["sole_x_max"] - x2["sole_x_min"]


def test_sway_grows_with_the_push_and_falls_with_the_mass(floor, x2):
    from wbvla_cli.evaluation.protocols import ComsConfig

    cfg = dataclasses.replace(ComsConfig(), duration_s=6.0)
    calm = floor.simulate(x2, dataclasses.replace(cfg, push_force_n=0.0), 8, 0, step=True)
    assert calm["sway_mean"] == 0.0 and calm["trials_needing_a_step"] == 0
    full = floor.simulate(x2, cfg, 8, 0, step=True)
    heavy = floor.simulate(x2, cfg, 8, 0, step=True, mass_scale=3.0)
    stay = floor.simulate(x2, cfg, 8, 0, step=True, return_speed=0.0)
    assert full["fell"] == 0 and full["capture_steps_per_trial"] > 0
    assert 0.0 < heavy["sway_mean"] < full["sway_mean"] <= stay["sway_mean"]


def test_bad_input_is_one_line(tmp_path):
    p = subprocess.run([sys.executable, str(SCRIPT), "--robot", "no-such-robot", "--out", str(tmp_path / "f.json")],
                       capture_output=True, text=True)  # fmt: skip
    assert p.returncode != 0 and p.stderr.strip().count("\n") == 0 and "no-such-robot" in p.stderr
    assert not (tmp_path / "f.json").exists()
