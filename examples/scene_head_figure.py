"""What a finetuned policy's auxiliary scene head reads from the view, against what the simulator recorded.

    python examples/scene_head_figure.py RUN OUT.png STORE [STORE ...] [--split val]
    python examples/scene_head_figure.py RUN OUT.png --episode pick-place:2 [--episode TASK:EP ...]

For a policy trained with ``--scene-weight`` (docs/vla.md, "An auxiliary scene pose"): on the first clip of
each task in ``--split`` (held-out by default), the head's estimate of the scene pose from each frame (the
task's object ahead and to the left of the pelvis, the pelvis yaw) beside the recorded ``scene_pose``, one row
of three panels per task. With ``--episode TASK:EP`` instead, the policy drives episode EP of the task suite
(evaluation seed ``--seed``, 0; the kinematic executor, as ``eval-sim --metric tasks``) and each row is its
head's estimate at every 10 Hz tick beside what the simulator measures then: what the head reads where the
policy's own states leave the demonstrations' paths ("Scene views" in docs/vla.md). Prints one JSON object:
per row the mean absolute errors.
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


def closed_loop(run: str, specs: list[str], seed: int) -> dict[str, dict]:
    """ "TASK:EP" -> {"t", "recorded", "estimated"} per 10 Hz tick of the policy driving that episode."""
    from wbvla_cli import tasks
    from wbvla_cli.errors import ConfigError
    from wbvla_cli.finetune.policy import FinetunedPolicy
    from wbvla_cli.tasks import executors
    from wbvla_cli.tasks.episode import run_episode
    from wbvla_cli.tasks.world import TaskWorld

    pol = FinetunedPolicy.load(run)
    if not pol.meta.get("scene_dim"):
        raise ConfigError(f"{run} has no scene head (finetune it with --scene-weight)")
    import torch

    norm = pol.meta["normalisation"]
    mean, std = np.asarray(norm["scene_mean"]), np.asarray(norm["scene_std"])

    @torch.no_grad()
    def estimate(obs) -> np.ndarray:  # the head reads the view and the instruction alone (no s_t)
        img = torch.from_numpy(np.array(obs.head_rgb, dtype=np.uint8))[None]
        return pol.actor.scene(img, pol.text)[0].numpy() * std + mean

    out: dict[str, dict] = {}
    for spec in specs:
        name, _, ep = spec.partition(":")
        if not ep.isdigit():
            raise ConfigError(f"--episode {spec!r}: give TASK:EPISODE, an episode number after the colon")
        task, k = tasks.get(name), int(ep)
        world = TaskWorld(pol.robot, task.layout(np.random.default_rng([seed, k]), "default", k))
        target = next(iter(world.layout.grasp_points))
        rows: list[tuple] = []

        class Logged:
            needs_image, privileged = True, False

            def reset(self, start):
                pol.reset(start)

            def act(self, obs, world=world, target=target, rows=rows):
                rel = world.to_base(world.body_pos(target))
                rows.append((world.time, (rel[0], rel[1], world.base_yaw), estimate(obs)))
                return pol.act(obs)

        try:
            res = run_episode(task, world, Logged(), executors.make("kinematic", pol.robot), variant="default",
                              seed=seed, episode=k, image_size=pol.image_size)  # fmt: skip
        finally:
            world.close()
        if res.reason.startswith("the policy raised"):
            raise ConfigError(f"{spec}: {res.reason}")
        out[spec] = {"t": np.array([r[0] for r in rows]), "recorded": np.array([r[1] for r in rows]),
                     "estimated": np.array([r[2] for r in rows])}  # fmt: skip
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run")
    ap.add_argument("out", type=Path)
    ap.add_argument("stores", nargs="*")
    ap.add_argument("--split", default="val", choices=("train", "val"))
    ap.add_argument(
        "--episode", action="append", default=[], help="TASK:EP: a closed-loop episode, not clips"
    )
    ap.add_argument("--seed", type=int, default=0, help="the evaluation seed of --episode")
    a = ap.parse_intermixed_args(argv)  # stores may follow --episode: refused below, in one line
    from wbvla_cli.errors import WbvlaError

    if bool(a.stores) == bool(a.episode):
        print("error: give demonstration STOREs or --episode TASK:EP, one of the two", file=sys.stderr)
        return 2
    try:
        rows = closed_loop(a.run, a.episode, a.seed) if a.episode else estimates(a.run, a.stores, a.split)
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
            ax.plot(d["t"], d["recorded"][:, j], label="measured" if a.episode else "recorded")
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
    print(json.dumps({"run": a.run, "split": "closed loop" if a.episode else a.split, "tasks": {
        t: {"x_m": round(float(e[0]), 4), "y_m": round(float(e[1]), 4), "yaw_rad": round(float(e[2]), 4)}
        for t, e in err.items()}}))  # fmt: skip
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
