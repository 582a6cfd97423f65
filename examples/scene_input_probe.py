"""Whether a policy's flags follow its scene head's estimate (``--scene-input``), teacher-forced.

    python examples/scene_input_probe.py RUN STORE [STORE ...] [--axis y] [--about -0.25] [--split train]

For each demonstration clip of the stores, at the first tick its operator gives a flag on ``--axis`` (x, y or
yaw), the policy's probability of the operator's flag and of the opposite one, first with the head's own
estimate and then with the estimate's matching component (the object ahead for x, the object to the left for
y, the heading for yaw) mirrored about ``--about``: the value the operator's walk ends at (pick-place's
sidestep brings the bag 0.25 m right of the pelvis: -0.25), so the mirror reverses the direction the
operator's rule would give. A decoder that reads the estimate moves probability from the operator's flag to
the opposite one; one that ignores it does not. Prints one JSON object. The measurement behind docs/vla.md's
"Scene views".
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "src"))


def probe(run: str, stores: list[str], axis: str, about: float, split: str) -> dict:
    import torch

    from wbvla_cli.contracts import FLAG_AXES
    from wbvla_cli.errors import ConfigError
    from wbvla_cli.finetune.data import load
    from wbvla_cli.finetune.train import Encoded, load_policy

    actor, tok, meta = load_policy(run)
    if not meta.get("scene_input"):
        raise ConfigError(f"{run} does not read its scene head's estimate (finetune it with --scene-input)")
    k = list(FLAG_AXES).index(axis)
    norm = meta["normalisation"]
    mean, std = float(norm["scene_mean"][k]), float(norm["scene_std"][k])
    demos = load(stores, scene=True)
    enc = Encoded(demos, norm, tok, int(meta["chunk"]), bool(meta["gripper_state"]), None,
                  bool(meta.get("time_state")), bool(meta.get("height_state", True)),
                  time_log=float(meta.get("time_log", 0.0)))  # fmt: skip
    dec, head, mirror = actor.decoder, actor.decoder._scene, [False]

    def scene(kv):  # the head's estimate, its component k mirrored about `about` when asked
        est = head(kv)
        if mirror[0]:
            est = est.clone()
            est[:, k] = ((2 * about - (est[:, k] * std + mean)) - mean) / std
        return est

    dec._scene = scene
    p = {"own": [0.0, 0.0], "mirrored": [0.0, 0.0]}  # [operator's flag, the opposite flag]
    clips = 0
    for c in range(len(demos.frames)):
        given = np.flatnonzero(demos.flags[c][:, k] != 1)
        if demos.split[c] != split or not len(given):
            continue
        t = int(given[0])
        label = int(demos.flags[c][t, k])  # 0 or 2 (-1 or +1)
        images, text, state, *_ = enc(np.array([[c, t]]), "cpu")
        for name, m in (("own", False), ("mirrored", True)):
            mirror[0] = m
            with torch.no_grad():
                probs = actor(images, text, state if meta["use_state"] else None)[2][0, 0, k].softmax(-1)
            p[name][0] += float(probs[label])
            p[name][1] += float(probs[2 - label])
        clips += 1
    if clips == 0:
        raise ConfigError(f"no {split} clip whose operator gives an {axis} flag in the stores")
    return {"run": run, "axis": axis, "about": about, "clips": clips,
            **{f"{name}_estimate": {"p_operator_flag": round(v[0] / clips, 4), "p_opposite_flag": round(v[1] / clips, 4)}
               for name, v in p.items()}}  # fmt: skip


def main() -> None:
    from wbvla_cli.errors import WbvlaError

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run")
    ap.add_argument("stores", nargs="+")
    ap.add_argument("--axis", default="y", choices=("x", "y", "yaw"))
    ap.add_argument("--about", type=float, default=-0.25)
    ap.add_argument("--split", default="train", choices=("train", "val"))
    a = ap.parse_args()
    try:
        print(json.dumps(probe(a.run, a.stores, a.axis, a.about, a.split)))
    except WbvlaError as e:
        sys.exit(f"error: {e}")


if __name__ == "__main__":
    main()
