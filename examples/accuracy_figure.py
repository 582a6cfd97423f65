"""Redraw an accuracy run's top-down trajectories with the legend named as wanted (docs/figures).

    python examples/accuracy_figure.py runs/eval-sim/<accuracy run> docs/figures/course_keeping_trajectories.png \
        --label lmo="x2-lmo, course keeping" --label velocity="x2-velocity, course keeping"

Reads the run's traces.npz (every policy's traces, keys ``<name>__<field>``) and draws what
``eval-sim --metric accuracy`` draws into trajectories.png, with ``--label NAME=LABEL`` renaming a policy.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

import numpy as np


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("run", type=Path)
    ap.add_argument("out", type=Path)
    ap.add_argument("--label", action="append", default=[], metavar="NAME=LABEL")
    args = ap.parse_args()
    npz = args.run / "traces.npz"
    if not npz.is_file():
        sys.exit(f"error: {args.run}: no traces.npz (an eval-sim --metric accuracy run directory)")
    if bad := [x for x in args.label if "=" not in x]:
        sys.exit(f"error: --label {bad[0]!r}: NAME=LABEL")
    labels = dict(x.split("=", 1) for x in args.label)
    traces: dict[str, dict] = {}
    with np.load(npz) as d:
        names = {key.split("__", 1)[0] for key in d.files}
        if unknown := sorted(set(labels) - names):
            sys.exit(f"error: --label {unknown[0]}: the run has {', '.join(sorted(names))}")
        for key in d.files:
            name, field = key.split("__", 1)
            traces.setdefault(labels.get(name, name), {})[field] = d[key]
    if any("prim" not in tr for tr in traces.values()):
        sys.exit(f"error: {args.run}: not an accuracy run (its traces have no primitives)")
    from wbvla_cli.evaluation import report

    with tempfile.TemporaryDirectory() as tmp:
        report.plot_accuracy(args.out, Path(tmp) / "yaw.png", traces)
    print(args.out)


if __name__ == "__main__":
    main()
