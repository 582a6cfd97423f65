"""examples/flag_bias_probe.py: a bias that is not a number, or an unknown mode, is one line and a non-zero
exit before eval-sim runs (the decision rule itself: tests/finetune/test_finetune.py)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

SCRIPT = Path(__file__).resolve().parents[2] / "examples" / "flag_bias_probe.py"


@pytest.mark.parametrize(("arg", "message"), [("high", "B must be a number (got 'high')"),
                                              ("1.4:late", "the modes are ':onset' and ':first' (got 'late')")])  # fmt: skip
def test_a_bad_bias_is_one_line_and_a_non_zero_exit(arg, message, tmp_path):
    p = subprocess.run([sys.executable, str(SCRIPT), arg, "eval-sim", "--metric", "tasks", "--runs-root", str(tmp_path)],
                       capture_output=True, text=True, timeout=120)  # fmt: skip
    assert p.returncode != 0 and message in p.stderr
    assert len(p.stderr.strip().splitlines()) == 1
    assert not any(tmp_path.iterdir())  # no run directory
