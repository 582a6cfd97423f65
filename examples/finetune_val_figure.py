"""Held-out curves of several finetune runs on one figure: how each row of docs/vla.md fits as it trains.

    python examples/finetune_val_figure.py OUT.png "LABEL=RUN" ["LABEL=RUN" ...]

Panels, per validation step of each run's ``metrics.jsonl``: the arm targets' L1 (rad), the locomotion flags'
accuracy, and with ``--scene-weight`` the scene head's place error on held-out demonstration frames and on
the labelled views off the paths (``--scene-views``). Runs whose LABELs agree up to a trailing ``seed N``
(``"scratch, seed 0"``, ``"scratch, seed 1"``) get one colour (solid, dashed, ... per seed), so a recipe's training seeds read as one row.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

PANELS = (("val_arm_l1_rad", "arm targets, L1 (rad)"), ("val_flag_accuracy", "locomotion flags, accuracy"),
          ("val_scene_xy_l1_m", "scene head on held-out frames (m)"),
          ("val_view_xy_l1_m", "scene head on views off the paths (m)"))  # fmt: skip


def curves(run: Path) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    from wbvla_cli.runs import read_metrics

    rows = [r for r in read_metrics(run) if any(k in r for k, _ in PANELS)]
    out = {}
    for k, _ in PANELS:
        pts = [(r["step"], r[k]) for r in rows if r.get(k) is not None]
        if pts:
            s, v = np.array(pts, dtype=float).T
            out[k] = (s, v)
    return out


def main(argv: list[str]) -> int:
    if len(argv) < 2 or any("=" not in a for a in argv[1:]):
        print('usage: python examples/finetune_val_figure.py OUT.png "LABEL=RUN" ...', file=sys.stderr)
        return 2
    runs = []
    for a in argv[1:]:
        label, run = a.split("=", 1)
        if not (Path(run) / "metrics.jsonl").is_file():
            print(f"error: {run}: not a finetune run (no metrics.jsonl)", file=sys.stderr)
            return 1
        runs.append((label, curves(Path(run))))
    if not any(c for _, c in runs):
        print("error: no validation points in these runs", file=sys.stderr)
        return 1
    from wbvla_cli.plotting import _plt

    plt = _plt()
    fig, axes = plt.subplots(1, len(PANELS), figsize=(4.2 * len(PANELS), 3.6))
    recipes: dict[str, int] = {}
    seen: dict[str, int] = {}
    styles = ("-", "--", ":", "-.")
    for label, c in runs:
        recipe = label.rsplit(" seed", 1)[0].rstrip(", ")
        colour = recipes.setdefault(recipe, len(recipes))
        n = seen[recipe] = seen.get(recipe, -1) + 1
        for ax, (k, _) in zip(axes, PANELS, strict=True):
            if k in c:
                ax.plot(*c[k], f"C{colour}{styles[n % len(styles)]}", lw=1.4, label=label)
    for ax, (_, title) in zip(axes, PANELS, strict=True):
        ax.set_title(title, fontsize=10)
        ax.set_xlabel("finetune step")
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7)
    fig.tight_layout()
    out = Path(argv[0])
    tmp = out.with_name(out.stem + ".tmp" + out.suffix)
    fig.savefig(tmp, dpi=90)
    tmp.replace(out)
    print(out)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
