"""The shipped reference controllers: found by name, complete, documented, and they run in every consumer."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from tests.conftest import run_cli
from wbvla_cli import reference_controllers as policies
from wbvla_cli.lmo import controllers as P
from wbvla_cli.lmo.export import ExportedPolicy
from wbvla_cli.lmo.runtime import PolicyRunner
from wbvla_cli.robots import registry


def test_both_reference_controllers_ship_with_a_training_record():
    assert policies.available() == ("x2-lmo", "x2-velocity")
    for name, mode in (("x2-lmo", "discrete"), ("x2-velocity", "velocity")):
        kind, path = P.resolve(name)
        assert kind == "exported" and path is not None
        pol = ExportedPolicy(path)
        assert pol.meta["robot"] == "x2" and pol.meta["command_space"]["mode"] == mode
        clock = next(f for f in pol.meta["observation"]["frame"] if f["name"] == "gait_clock")
        # the stepping reference with its sweep
        assert clock["reference_rad"] > 0 and min(clock["sweep_rad"]) > 0
        rec = json.loads((path / "training.json").read_text())
        legs = rec.get("legs", [rec])  # a run continued from another records the chain, oldest first
        assert legs[-1]["env_steps"] == rec["env_steps"] and [1, 2] in [leg["stages"] for leg in legs]
        total = rec.get("total_env_steps", rec["env_steps"])
        assert total == sum(leg["env_steps"] for leg in legs) > 1_000_000
        assert all(leg["cpu_hours"] > 0 for leg in legs)
        # what the sidecar runs beyond what was trained is on the record, and is what the sidecar holds
        for key, value in rec.get("run_time", {}).items():
            if key.startswith("gait_clock.recovery."):
                assert clock["recovery"][key.rsplit(".", 1)[1]] == value
        assert rec["run_time"]["gait_clock.recovery.baseline_s"] == 2.0
        assert rec["run_time"]["gait_clock.recovery.release_tilt"] == 0.1
        keeper = pol.meta["command_space"]["station_keeping"]
        assert rec["run_time"]["command_space.station_keeping"] == keeper
        assert keeper["start_m"] == 0.2 and keeper["start_rad"] == 0.0  # the position kept, not the heading
        assert PolicyRunner(pol, registry.get("x2"), 1).station is not None
        # course keeping on x2-lmo: the heading of a walk held once the command has been held 1 s, the sweep
        # lowered from then on; x2-velocity's cost its task suite (docs/model_card_x2.md, Course keeping)
        course = pol.meta["command_space"].get("course_keeping")
        assert rec["run_time"].get("command_space.course_keeping") == course
        if name == "x2-lmo":
            assert course == {"start_m": 0.0, "stop_m": 0.03, "start_rad": 0.1, "stop_rad": 0.03, "engage_s": 1.0,
                              "engaged_sweep": [0.7, 0.7, 1.0]}  # fmt: skip
            assert PolicyRunner(pol, registry.get("x2"), 1).course is not None
        else:
            assert course is None
        assert sum(f.stat().st_size for f in path.iterdir()) < 5_000_000  # small files
    # both trained with the same budget, leg by leg
    a, b = (json.loads((P.resolve(n)[1] / "training.json").read_text()) for n in ("x2-lmo", "x2-velocity"))
    steps = [[leg["env_steps"] for leg in r.get("legs", [r])] for r in (a, b)]
    assert steps[0] == steps[1]


@pytest.mark.slow
def test_reference_controllers_by_name_in_eval_sim(tmp_path):
    p = run_cli("eval-sim", "--metric", "accuracy", "--policy", "x2-lmo", "--policy", "x2-velocity", "--trials", "2",
                "--json", "--runs-root", str(tmp_path))  # fmt: skip
    assert p.returncode == 0, p.stderr[-2000:]
    out = json.loads(p.stdout)
    assert set(out["policies"]) == {"x2-lmo", "x2-velocity"}
    for cells in out["policies"].values():
        assert all(c["falls"] == 0 for c in cells.values())
        # they walk and turn: a controller that stands still scores 1.5 m and 1.5 rad here (x2-velocity walks
        # sideways along an arc: 1.15 +- 0.13 m over 10 trials, docs/model_card_x2.md)
        assert cells["forward_backward"]["pos_err_mean"] < 1.0 and cells["left_right"]["pos_err_mean"] < 1.3
        assert cells["turning"]["yaw_err_mean"] < 1.0


@pytest.mark.slow
def test_reference_controller_as_the_task_executor(tmp_path):
    p = run_cli("eval-sim", "--metric", "tasks", "--task", "cart-pushing", "--episodes", "1", "--videos", "0",
                "--executor", "lmo:x2-lmo", "--json", "--runs-root", str(tmp_path))  # fmt: skip
    assert p.returncode == 0, p.stderr[-2000:]
    line = json.loads((Path(json.loads(p.stdout)["run_dir"]) / "episodes.jsonl").read_text().splitlines()[0])
    assert line["executor"] == "lmo:x2-lmo"


@pytest.mark.slow
def test_the_shipped_course_keeping_walks_straighter_than_the_sidecar_without_it(tmp_path):
    """examples/sidecar_variant.py writes the same weights with other run-time settings (docs/model_card_x2.md,
    Course keeping): ``--preset off`` without course keeping, ``--preset course`` with the sweep lowered all
    the time; the accuracy protocol scores the shipped sidecar (the heading kept, the sweep lowered once a walk
    has been held 1 s) closer to the command than the one without. A bad setting is a one-line error and
    leaves no directory."""
    import subprocess
    import sys

    script = Path(__file__).resolve().parents[2] / "examples" / "sidecar_variant.py"
    var = tmp_path / "x2-lmo-course"
    p = subprocess.run([sys.executable, str(script), "x2-lmo", str(var), "--preset", "course"], capture_output=True,
                       text=True)  # fmt: skip
    assert p.returncode == 0, p.stderr
    meta = json.loads((var / "policy.json").read_text())
    clock = next(f for f in meta["observation"]["frame"] if f["name"] == "gait_clock")
    assert clock["sweep_rad_trained"] == [0.12, 0.12, 0.075] and clock["sweep_rad"] == [0.084, 0.084, 0.075]
    assert json.loads((var / "training.json").read_text())["variant"]["of"] == "x2-lmo"
    assert PolicyRunner(ExportedPolicy(var), registry.get("x2"), 1).course.engage == 50
    off = tmp_path / "x2-lmo-off"
    p = subprocess.run([sys.executable, str(script), "x2-lmo", str(off), "--preset", "off"], capture_output=True,
                       text=True)  # fmt: skip
    assert p.returncode == 0, p.stderr
    assert "course_keeping" not in json.loads((off / "policy.json").read_text())["command_space"]
    assert PolicyRunner(ExportedPolicy(off), registry.get("x2"), 1).course is None
    bad = subprocess.run([sys.executable, str(script), "x2-lmo", str(tmp_path / "bad"), "--course-keeping",
                          '{"start_m": 0.1}'], capture_output=True, text=True)  # fmt: skip
    assert bad.returncode == 2 and bad.stderr.strip().count("\n") == 0
    assert "course_keeping needs" in bad.stderr
    assert not (tmp_path / "bad").exists() and not (tmp_path / "bad.tmp").exists()
    nan = subprocess.run([sys.executable, str(script), "x2-lmo", str(tmp_path / "bad"), "--course-keeping",
                          '{"start_m": "a", "stop_m": 0.03, "start_rad": 0.1, "stop_rad": 0.03}'], capture_output=True,
                         text=True)  # fmt: skip
    assert nan.returncode == 2 and "not a number" in nan.stderr and "Traceback" not in nan.stderr
    assert not (tmp_path / "bad").exists() and not (tmp_path / "bad.tmp").exists()
    p = run_cli("eval-sim", "--metric", "accuracy", "--policy", str(off), "--policy", "x2-lmo", "--trials", "2",
                "--json", "--runs-root", str(tmp_path / "runs"))  # fmt: skip
    assert p.returncode == 0, p.stderr[-2000:]
    without, shipped = json.loads(p.stdout)["policies"].values()
    # 10 trials, seed 0: 0.41 -> 0.20 m forward/backward, 0.59 -> 0.42 m lateral, 0.21 -> 0.07 rad forward yaw
    assert shipped["forward_backward"]["pos_err_mean"] < without["forward_backward"]["pos_err_mean"] - 0.1
    assert shipped["left_right"]["pos_err_mean"] < without["left_right"]["pos_err_mean"]
    assert shipped["forward_backward"]["yaw_err_mean"] < without["forward_backward"]["yaw_err_mean"]
    # the docs figure, relabelled
    figure = Path(__file__).resolve().parents[2] / "examples" / "accuracy_figure.py"
    run = json.loads(p.stdout)["run_dir"]
    fig = subprocess.run([sys.executable, str(figure), run, str(tmp_path / "t.png"), "--label", "lmo=x2-lmo, no course keeping"],
                         capture_output=True, text=True)  # fmt: skip
    assert fig.returncode == 0, fig.stderr
    assert (tmp_path / "t.png").read_bytes()[:4] == b"\x89PNG"
    fig = subprocess.run([sys.executable, str(figure), str(tmp_path), str(tmp_path / "u.png")], capture_output=True,
                         text=True)  # fmt: skip
    assert fig.returncode != 0 and "no traces.npz" in fig.stderr and not (tmp_path / "u.png").exists()
