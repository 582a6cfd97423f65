"""How well a finetuned policy's scene head reads the scene from views off the demonstrations' paths.

    python examples/view_probe.py RUN STORE [STORE ...] [--views 64] [--seed 900] [--sheet OUT.png]

Renders ``--views`` labelled views per task of the stores' training demonstrations (finetune/views.py: a
pre-grasp frame's pose perturbed, in a layout of ``--seed``, a seed neither the demonstrations nor the
evaluation use) and prints one JSON object: per task the head's mean error on them (the object's x, y in m,
the pelvis yaw in rad) beside the error of always answering the views' mean, the baseline of a head that
reads nothing of the view. The measurement behind docs/vla.md's "Scene views". ``--sheet`` writes a contact
sheet of the first views of each task.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "src"))
os.environ.setdefault(
    "MUJOCO_GL", "egl"
)  # offscreen rendering, before anything loads mujoco (as the CLI does)


def probe(run: str, stores: list[str], n: int, seed: int, sheet: str | None = None) -> dict:
    from wbvla_cli.errors import ConfigError
    from wbvla_cli.finetune.data import load
    from wbvla_cli.finetune.policy import FinetunedPolicy
    from wbvla_cli.finetune.train import EncodedViews, view_errors
    from wbvla_cli.finetune.views import render_views

    pol = FinetunedPolicy.load(run)
    if not pol.meta.get("scene_dim"):
        raise ConfigError(f"the policy {run} has no scene head (finetune it with --scene-weight)")
    views = render_views(load(stores, scene=True), n, seed)
    out: dict = {"run": run, "views_per_task": n, "seed": seed, "tasks": {}}
    for name in sorted(set(views.task)):
        v = views.of_task(name)
        err = view_errors(pol.actor, EncodedViews(v, pol.tokenizer, pol.meta["normalisation"]), pol.device)
        mean = np.abs(v.scene - v.scene.mean(0))
        out["tasks"][name] = {"xy_l1_m": round(err["view_xy_l1_m"], 4),
                              "yaw_l1_rad": round(err["view_yaw_l1_rad"], 4),
                              "mean_answer_xy_l1_m": round(float(mean[:, :2].mean()), 4),
                              "mean_answer_yaw_l1_rad": round(float(mean[:, 2].mean()), 4)}  # fmt: skip
    if sheet:
        from wbvla_cli.plotting import contact_sheet

        first = np.concatenate([views.of_task(t).images[:8] for t in sorted(set(views.task))])
        contact_sheet(
            sheet, first, cols=8, title=f"scene views, seed {seed}: " + ", ".join(sorted(set(views.task)))
        )
    return out


def main() -> None:
    from wbvla_cli.errors import WbvlaError

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run")
    ap.add_argument("stores", nargs="+")
    ap.add_argument("--views", type=int, default=64)
    ap.add_argument("--seed", type=int, default=900)
    ap.add_argument("--sheet", default=None)
    a = ap.parse_args()
    if a.views < 1:
        sys.exit("error: --views must be at least 1")
    try:
        print(json.dumps(probe(a.run, a.stores, a.views, a.seed, a.sheet)))
    except WbvlaError as e:
        sys.exit(f"error: {e}")


if __name__ == "__main__":
    main()
