"""examples/finetune_val_figure.py: the held-out curves of finetune runs as one PNG, read from each run's
metrics; a directory that is not a finetune run is one line and a non-zero exit, and nothing is written."""

from __future__ import annotations

import importlib.util
import json
import subprocess
import sys
from pathlib import Path

import numpy as np

SCRIPT = Path(__file__).resolve().parents[2] / "examples" / "finetune_val_figure.py"


def test_the_curves_are_the_runs_validation_points(lora_run, tmp_path):
    spec = importlib.util.spec_from_file_location("finetune_val_figure", SCRIPT)
    mod = importlib.util.module_from_spec(spec)  # type: ignore[arg-type]
    spec.loader.exec_module(mod)  # type: ignore[union-attr]
    run = Path(lora_run["run_dir"])
    logged = [json.loads(ln) for ln in (run / "metrics.jsonl").read_text().splitlines()]
    val = [(m["step"], m["val_arm_l1_rad"]) for m in logged if "val_arm_l1_rad" in m]
    assert val  # the fixture validates every 5 steps
    steps, arm = mod.curves(run)["val_arm_l1_rad"]
    np.testing.assert_allclose(np.c_[steps, arm], np.array(val, dtype=float))
    out = tmp_path / "val.png"
    p = subprocess.run([sys.executable, str(SCRIPT), str(out), f"lora, seed 0={run}", f"lora, seed 1={run}"],
                       capture_output=True, text=True, timeout=300)  # fmt: skip
    assert p.returncode == 0, p.stderr
    assert out.read_bytes()[:4] == b"\x89PNG" and not list(tmp_path.glob("*.tmp.png"))


def test_a_directory_that_is_not_a_finetune_run_is_one_line(tmp_path):
    out = tmp_path / "val.png"
    p = subprocess.run([sys.executable, str(SCRIPT), str(out), f"x={tmp_path}"], capture_output=True, text=True,
                       timeout=120)  # fmt: skip
    assert p.returncode == 1 and "not a finetune run" in p.stderr
    assert len(p.stderr.strip().splitlines()) == 1 and not out.exists()
    p = subprocess.run([sys.executable, str(SCRIPT), str(out)], capture_output=True, text=True, timeout=120)
    assert p.returncode == 2 and not out.exists()
