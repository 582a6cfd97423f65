"""Accuracy of the automatic primitive labeller on synthetic clips with ground truth.

    python benchmarks/egomotion_labels.py --json [--clips 400] [--seed 2026] [--png FIGURE]

Clips come from the loco generator at its defaults (128x128, 15 fps, 3 s, rooms, eye heights and
pitches drawn per clip); the labeller is not told the rig's pitch, field of view or eye height. Prints
per-clip accuracy over the eight primitives, per-primitive recall, the confusion matrix (rows: truth,
columns: label) and the labelling time per clip; --png draws the matrix. Target: accuracy >= 0.8.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np  # noqa: E402


def main(argv: list[str] | None = None) -> int:
    from wbvla_cli.data import egomotion as E
    from wbvla_cli.data import primitives as P
    from wbvla_cli.data.synth_loco import LocoGenerator, LocoSynthConfig

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--clips", type=int, default=400)
    ap.add_argument("--seed", type=int, default=2026)
    ap.add_argument("--png", default=None)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    labels = list(E.LABELS)
    truth_names = list(P.LOCOMOTION)
    cm = np.zeros((len(truth_names), len(labels)), dtype=int)
    g = LocoGenerator(LocoSynthConfig(), seed=args.seed)
    t_label = 0.0
    for i in range(args.clips):
        c = g.clip(i)
        t = time.perf_counter()
        lab, _conf = E.label_clip(c.frames, c.attrs["fps"])
        t_label += time.perf_counter() - t
        cm[truth_names.index(c.attrs["primitive"]), labels.index(lab)] += 1
    g.close()
    acc = float(np.trace(cm[:, : len(truth_names)]) / cm.sum())
    recall = {p: float(cm[k, k] / max(cm[k].sum(), 1)) for k, p in enumerate(truth_names)}
    out = {
        "clips": int(cm.sum()),
        "accuracy": round(acc, 4),
        "recall": {k: round(v, 3) for k, v in recall.items()},
        "labels": labels,
        "confusion": cm.tolist(),
        "label_ms_per_clip": round(1000 * t_label / max(args.clips, 1), 1),
        "seed": args.seed,
    }
    if args.png:
        from wbvla_cli.plotting import _plt

        plt = _plt()
        fig, ax = plt.subplots(figsize=(7.5, 5.5))
        ax.imshow(cm / np.maximum(cm.sum(1, keepdims=True), 1), cmap="Blues", vmin=0, vmax=1)
        for r in range(cm.shape[0]):
            for k in range(cm.shape[1]):
                if cm[r, k]:
                    ax.text(
                        k,
                        r,
                        str(cm[r, k]),
                        ha="center",
                        va="center",
                        fontsize=8,
                        color="white" if cm[r, k] > 0.6 * cm[r].sum() else "black",
                    )
        ax.set_xticks(range(len(labels)), labels, rotation=40, ha="right", fontsize=8)
        ax.set_yticks(range(len(truth_names)), truth_names, fontsize=8)
        ax.set_xlabel("automatic label")
        ax.set_ylabel("ground truth")
        ax.set_title(f"ego-motion labeller: {cm.sum()} synthetic clips, accuracy {acc:.3f}")
        fig.tight_layout()
        fig.savefig(args.png, dpi=110)
        plt.close(fig)
    print(json.dumps(out) if args.json else json.dumps(out, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
