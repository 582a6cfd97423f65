"""examples/first_ticks_probe.py: a finetuned policy fed its own demonstrations' first ticks, teacher-forced,
against the operator's flags; no clip to probe is one line and a non-zero exit."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

from wbvla_cli.data.store import ClipStore

SCRIPT = Path(__file__).resolve().parents[2] / "examples" / "first_ticks_probe.py"


def test_the_probe_scores_the_policy_on_the_operators_first_flags(demo_store, lora_run):
    with ClipStore(str(demo_store)) as st:
        train = [i for i, c in enumerate(st.clips) if c.split == "train"]
        first = [st.per_frame(i, "loco_command")[:3, :3] for i in train]
    p = subprocess.run([sys.executable, str(SCRIPT), lora_run["run_dir"], str(demo_store), "--ticks", "3"],
                       capture_output=True, text=True, timeout=300)  # fmt: skip
    assert p.returncode == 0, p.stderr
    res = json.loads(p.stdout)
    assert res["clips"] == len(train) and len(res["ticks"]) == 3
    for t, row in enumerate(res["ticks"]):
        for ax, name in enumerate(("x", "y", "yaw")):
            share = sum(abs(f[t, ax]) > 0.5 for f in first) / len(train)
            assert abs(row[name]["operator_flag_share"] - share) < 1e-3
            p_flag = row[name]["p_operator_flag"]
            assert (p_flag is None) == (share == 0) and (p_flag is None or 0.0 <= p_flag <= 1.0)
    bad = subprocess.run([sys.executable, str(SCRIPT), lora_run["run_dir"], str(demo_store), "--task", "pick-place"],
                         capture_output=True, text=True, timeout=300)  # fmt: skip
    assert bad.returncode != 0 and "no train demonstration clips of pick-place" in bad.stderr
    assert len(bad.stderr.strip().splitlines()) == 1
