"""A Table-4-style markdown table from an eval-sim accuracy run and a coms run, beside the paper's values.

    python examples/table4.py runs/eval-sim/<accuracy run> runs/eval-sim/<coms run>

Rows: the evaluated policies, then the paper's LMO and velocity-based rows (Table 4, its MuJoCo X2 model and
protocol; ours is wbvla's X2-layout robot and the same protocol). Cells: position / yaw error (m / rad) for the
three primitives, CoM sway (m) standing and squatting, mean +- std; falls/trials where any trial fell.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

PAPER = {
    "LMO (paper)": (
        "0.21±0.01 / 0.05±0.01",
        "0.55±0.01 / 0.06±0.01",
        "0.05±0.01 / 0.19±0.01",
        "0.03±0.02",
        "0.03±0.02",
    ),
    "vel.-based (paper)": (
        "0.24±0.04 / 0.12±0.02",
        "0.60±0.05 / 0.17±0.06",
        "0.26±0.01 / 0.20±0.06",
        "0.06±0.04",
        "0.05±0.04",
    ),
}
ACC = ("forward_backward", "left_right", "turning")
COMS = ("standing", "squatting")


def _pm(m, s) -> str:
    return "-" if m is None else f"{m:.2f}±{(s or 0.0):.2f}"


def _falls(c) -> str:
    return f" ({c['falls']}/{c['trials']} fell)" if c.get("falls") else ""


def main() -> None:
    acc = json.loads((Path(sys.argv[1]) / "results.json").read_text())["policies"]
    coms = json.loads((Path(sys.argv[2]) / "results.json").read_text())["policies"]
    head = ["method", "forward & backward", "left & right", "turning", "CoMS standing", "CoMS squatting"]
    rows = []
    for name in acc:
        a, c = acc[name], coms.get(name, {})
        cells = [_pm(a[k]["pos_err_mean"], a[k]["pos_err_std"]) + " / " + _pm(a[k]["yaw_err_mean"], a[k]["yaw_err_std"])
                 + _falls(a[k]) for k in ACC]  # fmt: skip
        cells += [(_pm(c[k]["coms_mean"], c[k]["coms_std"]) + _falls(c[k])) if k in c else "-" for k in COMS]
        rows.append([name, *cells])
    rows += [[k, *v] for k, v in PAPER.items()]
    print("| " + " | ".join(head) + " |")
    print("|" + "---|" * len(head))
    for r in rows:
        print("| " + " | ".join(r) + " |")


if __name__ == "__main__":
    main()
