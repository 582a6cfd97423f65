"""examples/scene_input_probe.py: a --scene-input policy's flag at the operator's first flag tick, with its head's
estimate and with the estimate mirrored; a policy that does not read the estimate is one line and a non-zero
exit."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

from tests.conftest import finetune_run

SCRIPT = Path(__file__).resolve().parents[2] / "examples" / "scene_input_probe.py"


def test_the_probe_compares_the_flag_with_its_estimate_and_mirrored(demo_store, tmp_path):
    run = finetune_run(tmp_path, "--vla", "none", "--data", str(demo_store), "--width", "32", "--depth", "1",
                       "--heads", "2", "--scene-weight", "1", "--scene-input")  # fmt: skip
    p = subprocess.run([sys.executable, str(SCRIPT), run["run_dir"], str(demo_store), "--axis", "x", "--about", "0.4"],
                       capture_output=True, text=True, timeout=300)  # fmt: skip
    assert p.returncode == 0, p.stderr
    res = json.loads(p.stdout)
    assert res["axis"] == "x" and res["clips"] >= 1  # every cart demonstration walks ahead
    own, mirrored = res["own_estimate"], res["mirrored_estimate"]
    for v in (*own.values(), *mirrored.values()):
        assert 0.0 <= v <= 1.0
    assert own != mirrored  # the decoder reads the estimate: mirroring it moves the flag's probabilities
    plain = finetune_run(tmp_path / "plain", "--vla", "none", "--data", str(demo_store), "--width", "32",
                         "--depth", "1", "--heads", "2", "--scene-weight", "1")  # fmt: skip
    bad = subprocess.run([sys.executable, str(SCRIPT), plain["run_dir"], str(demo_store)],
                         capture_output=True, text=True, timeout=300)  # fmt: skip
    assert bad.returncode != 0 and "--scene-input" in bad.stderr
    assert len(bad.stderr.strip().splitlines()) == 1
