"""The shipped reference controllers: found by name, complete, documented, and they run in every consumer."""

from __future__ import annotations

import json
from pathlib import Path

from tests.conftest import run_cli
from wbvla_cli import policies
from wbvla_cli.evaluation import policies as P
from wbvla_cli.lmo.export import ExportedPolicy


def test_both_reference_controllers_ship_with_a_training_record():
    assert policies.available() == ("x2-lmo", "x2-velocity")
    for name, mode in (("x2-lmo", "discrete"), ("x2-velocity", "velocity")):
        kind, path = P.resolve(name)
        assert kind == "exported" and path is not None
        pol = ExportedPolicy(path)
        assert pol.meta["robot"] == "x2" and pol.meta["command_space"]["mode"] == mode
        assert any(f["name"] == "gait_clock" for f in pol.meta["observation"]["frame"])
        rec = json.loads((path / "training.json").read_text())
        assert rec["env_steps"] > 1_000_000 and rec["cpu_hours"] > 0 and rec["stages"] == [1, 2]
        assert sum(f.stat().st_size for f in path.iterdir()) < 5_000_000  # small files
    # both trained with the same budget
    a, b = (json.loads((P.resolve(n)[1] / "training.json").read_text()) for n in ("x2-lmo", "x2-velocity"))
    assert a["env_steps"] == b["env_steps"]


def test_reference_controllers_by_name_in_eval_sim(tmp_path):
    p = run_cli("eval-sim", "--metric", "accuracy", "--policy", "x2-lmo", "--policy", "x2-velocity", "--trials", "2",
                "--json", "--runs-root", str(tmp_path))  # fmt: skip
    assert p.returncode == 0, p.stderr[-2000:]
    out = json.loads(p.stdout)
    assert set(out["policies"]) == {"x2-lmo", "x2-velocity"}
    for cells in out["policies"].values():
        assert all(c["falls"] == 0 for c in cells.values())


def test_reference_controller_as_the_task_executor(tmp_path):
    p = run_cli("eval-sim", "--metric", "tasks", "--task", "cart-pushing", "--episodes", "1", "--videos", "0",
                "--executor", "lmo:x2-lmo", "--json", "--runs-root", str(tmp_path))  # fmt: skip
    assert p.returncode == 0, p.stderr[-2000:]
    line = json.loads((Path(json.loads(p.stdout)["run_dir"]) / "episodes.jsonl").read_text().splitlines()[0])
    assert line["executor"] == "lmo:x2-lmo"
