"""What a finetuned policy's auxiliary scene head reads from the view, against what the simulator recorded.

    python examples/scene_head_figure.py RUN OUT.png STORE [STORE ...] [--split val]

For a policy trained with ``--scene-weight`` (docs/vla.md, "An auxiliary scene pose"): on the first clip of
each task in ``--split`` (held-out by default), the head's estimate of the scene pose from each frame (the
task's object ahead and to the left of the pelvis, the pelvis yaw) beside the recorded ``scene_pose``, one row
of three panels per task. Prints one JSON object: per task the mean absolute errors over that clip.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "src"))

PANELS = (("object ahead (m)", 0), ("object to the left (m)", 1), ("pelvis yaw (rad)", 2))


def estimates(run: str, stores: list[str], split: str) -> dict[str, dict]:
    """task -> {"t": (T,) s, "recorded": (T, 3), "estimated": (T, 3)} for the first clip of ``split``."""
    import torch

    from wbvla_cli.errors import ConfigError
    from wbvla_cli.finetune.data import load
    from wbvla_cli.finetune.train import Encoded, load_policy

    actor, tok, meta = load_policy(run)
    if not meta.get("scene_dim"):
        raise ConfigError(f"{run} has no scene head (finetune it with --scene-weight)")
    demos = load(stores, scene=True)
    enc = Encoded(demos, meta["normalisation"], tok, int(meta["chunk"]), bool(meta["gripper_state"]), None,
                  bool(meta.get("time_state")), bool(meta.get("height_state", True)),
                  time_log=float(meta.get("time_log", 0.0)))  # fmt: skip
    out: dict[str, dict] = {}
    for c, task in enumerate(demos.task):
        if demos.split[c] != split or task in out:
            continue
        idx = np.stack([np.full(len(demos.frames[c]), c), np.arange(len(demos.frames[c]))], 1)
        est = []
        for i in range(0, len(idx), 64):
            images, text, state, *_ = enc(idx[i : i + 64], "cpu")
            with torch.no_grad():
                _, extras = actor(images, text, state if meta["use_state"] else None, scene=True)
            est.append(extras["scene"].numpy() * enc.sc_std + enc.sc_mean)
        out[task] = {
            "t": idx[:, 1] / demos.fps[c],
            "recorded": demos.scene[c],
            "estimated": np.concatenate(est),
        }
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run")
    ap.add_argument("out", type=Path)
    ap.add_argument("stores", nargs="+")
    ap.add_argument("--split", default="val", choices=("train", "val"))
    a = ap.parse_args(argv)
    from wbvla_cli.errors import WbvlaError

    try:
        rows = estimates(a.run, a.stores, a.split)
    except WbvlaError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    if not rows:
        print(f"error: no {a.split} clip in the stores", file=sys.stderr)
        return 2
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(len(rows), len(PANELS), figsize=(11, 2.2 * len(rows)), squeeze=False)
    for r, (task, d) in enumerate(sorted(rows.items())):
        for k, (name, j) in enumerate(PANELS):
            ax = axes[r, k]
            ax.plot(d["t"], d["recorded"][:, j], label="recorded")
            ax.plot(d["t"], d["estimated"][:, j], label="estimated from the view")
            ax.set_title(f"{task}: {name}", fontsize=9)
        axes[r, 0].legend(fontsize=7)
    for ax in axes[-1]:
        ax.set_xlabel("time since the instruction (s)")
    fig.tight_layout()
    a.out.parent.mkdir(parents=True, exist_ok=True)
    tmp = a.out.with_name(a.out.stem + ".tmp.png")
    fig.savefig(tmp, dpi=100)
    tmp.replace(a.out)  # a complete figure or none
    err = {task: np.abs(d["estimated"] - d["recorded"]).mean(0) for task, d in rows.items()}
    print(json.dumps({"run": a.run, "split": a.split, "tasks": {
        t: {"x_m": round(float(e[0]), 4), "y_m": round(float(e[1]), 4), "yaw_rad": round(float(e[2]), 4)}
        for t, e in err.items()}}))  # fmt: skip
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
