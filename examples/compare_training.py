"""Compare train-lmo runs: per-iteration curves of several runs on one figure.

    python examples/compare_training.py runs/train-lmo/<run-a> runs/train-lmo/<run-b> --out compare.png
    python examples/compare_training.py <first-leg>+<second-leg> ...   # a run continued with --init, end to end

Panels: mean episode length of the live envs (alive_s), fall rate of ended episodes, and the speed along the
commanded direction over the reference speed per axis (progress_x, progress_y, progress_yaw), which is what
tells walking from standing still when told to walk.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from wbvla_cli.plotting import _plt
from wbvla_cli.runs import read_metrics


def smooth(y: np.ndarray, k: int) -> np.ndarray:
    if k <= 1 or len(y) < k:
        return y
    ok = np.isfinite(y)
    y = np.where(ok, y, 0.0)
    w = np.ones(k)
    return np.convolve(y, w, "same") / np.maximum(np.convolve(ok.astype(float), w, "same"), 1e-9)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("runs", nargs="+", help="run directories; A+B plots B (started --init A) after A")
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--smooth", type=int, default=9)
    a = ap.parse_args()
    plt = _plt()
    keys = [("alive_s", "live episode age (s)"), ("fall_rate", "fall rate of ended episodes"),
            ("progress_x", "forward: speed / reference"), ("progress_y", "lateral: speed / reference"),
            ("progress_yaw", "turning: rate / reference"), ("still_speed", "speed when told to stand (m/s)")]  # fmt: skip
    fig, axes = plt.subplots(2, 3, figsize=(13, 6.5))
    for spec in a.runs:
        legs = [Path(p) for p in spec.split("+")]
        rows, x, offset, marks = [], [], 0, []
        for leg in legs:
            r = read_metrics(leg)
            rows += r
            x += [offset + k + 1 for k in range(len(r))]
            offset += len(r)
            marks.append(offset)
        run = legs[-1]
        cfg = json.loads((run / "config.json").read_text())
        label = f"{cfg.get('controller')} ({'+'.join(p.name for p in legs)})"
        x = np.array(x)
        for ax, (k, title) in zip(axes.ravel(), keys, strict=True):
            y = np.array([r.get(k, np.nan) if r.get(k) is not None else np.nan for r in rows], dtype=float)
            ax.plot(x, smooth(y, a.smooth), label=label, lw=1.3)
            for m in marks[:-1]:
                ax.axvline(m, color="0.6", lw=0.8, ls="--")
            ax.set_title(title, fontsize=10)
            ax.set_xlabel("PPO iteration")
            ax.grid(alpha=0.3)
    axes[0, 0].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(a.out, dpi=90)
    print(a.out)


if __name__ == "__main__":
    main()
