"""Table 4 as a figure: our rows (eval-sim's --json of one accuracy and one coms run) beside the paper's.

    wbvla eval-sim --metric accuracy --policy x2-lmo --policy ... --trials 10 --seed 0 --json > acc.json
    wbvla eval-sim --metric coms --policy x2-lmo --policy ... --trials 10 --seed 0 --json > coms.json
    python examples/table4_figure.py acc.json coms.json --out table4.png [--label NAME=LABEL ...]

Eight panels, one per column of the table (position and yaw error of the three accuracy cells, the CoM sway
standing and squatting), one bar per controller with its spread over trials; a hatched bar is the paper's
figure for the matching row. A cell where the robot fell in every trial has no sway to draw and says so; other
falls are written above the bar.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from wbvla_cli.plotting import _plt

# Paper Table 4 (MuJoCo, the real robot's controller): (pos, yaw) per accuracy cell, then standing, squatting sway
PAPER = {
    "lmo": ((0.21, 0.05), (0.55, 0.06), (0.05, 0.19), 0.03, 0.03),
    "lmo-no-dir": ((0.24, 0.07), (0.61, 0.09), (0.05, 0.28), 0.04, 0.03),
    "lmo-no-stage2": ((0.27, 0.09), (0.72, 0.11), (0.20, 0.32), 0.05, 0.07),
    "lmo-no-stage1": ((0.30, 0.11), (0.66, 0.13), (0.46, 0.34), 0.05, 0.04),
    "velocity": ((0.24, 0.12), (0.60, 0.17), (0.26, 0.20), 0.06, 0.05),
}
ALIASES = {"x2-lmo": "lmo", "x2-velocity": "velocity"}
CELLS = ("forward_backward", "left_right", "turning")
COLUMNS = [(c, k) for c in CELLS for k in ("pos_err", "yaw_err")] + [
    ("standing", "coms"),
    ("squatting", "coms"),
]


def paper_value(row: str, col: int) -> float:
    p = PAPER[row]
    return float(p[col // 2][col % 2]) if col < 6 else float(p[col - 3])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("accuracy", type=Path)
    ap.add_argument("coms", type=Path)
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--label", action="append", default=[], help="POLICY=LABEL (a run path's short name)")
    args = ap.parse_args()
    acc = json.loads(args.accuracy.read_text())["policies"]
    coms = json.loads(args.coms.read_text())["policies"]
    labels = dict(x.split("=", 1) for x in args.label)
    names = list(acc)
    plt = _plt()
    fig, axes = plt.subplots(2, 4, figsize=(16, 7))
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for j, (cell, key) in enumerate(COLUMNS):
        ax = axes.flat[j]
        src = acc if j < 6 else coms
        for i, name in enumerate(names):
            c = src[name][cell]
            mean, std = c.get(f"{key}_mean"), c.get(f"{key}_std")
            x = 2 * i
            row = ALIASES.get(name, name)
            if mean is None:
                ax.text(x, 0.0, "all fell", rotation=90, ha="center", va="bottom", fontsize=8)
            else:
                ax.bar(x, mean, yerr=std or 0.0, color=colours[i % len(colours)], capsize=3)
                if c.get("falls"):
                    ax.text(
                        x, mean + (std or 0.0), f"{c['falls']} fell", ha="center", va="bottom", fontsize=7
                    )
            if row in PAPER:
                ax.bar(x + 0.8, paper_value(row, j), color="white", edgecolor=colours[i % len(colours)],
                       hatch="//")  # fmt: skip
        ax.margins(y=0.15)
        ax.set_xticks([2 * i + 0.4 for i in range(len(names))])
        ax.set_xticklabels([labels.get(n, n) for n in names], rotation=30, ha="right", fontsize=8)
        unit = "m" if key != "yaw_err" else "rad"
        what = {"pos_err": "position error", "yaw_err": "yaw error", "coms": "CoM sway"}[key]
        ax.set_title(f"{cell.replace('_', ' & ')}: {what} ({unit})", fontsize=9)
    fig.suptitle("Table 4 protocols: ours (solid, mean and spread over trials) and the paper's (hatched)")
    fig.tight_layout()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out, dpi=110)
    print(json.dumps({"out": str(args.out), "policies": names}))


if __name__ == "__main__":
    main()
