"""How close a finetuned policy's arm targets put the hands, teacher-forced on demonstrations.

    python examples/openloop_hand_error.py RUN STORE [STORE ...] [--clips 3] [--split train] [--out FILE.json]

The held-out arm L1 of ``val.json`` is an error in joint space, averaged over 14 joints and every step; a grasp
needs a hand within the grasp radius (5 cm, docs/tasks.md) at the step the gripper closes. This script runs
the policy on a demonstration's own frames, state and instruction (no closed loop, no ensembling: the first
action of each tick's chunk), puts the predicted and the recorded arm targets through the robot's forward
kinematics (the pelvis frame, so the base does not enter) and reports per task the distance between the hands
they give: the mean and 90th percentile over the clip, and at each step where the demonstration closes a
gripper. On the training clips (``--split train``) it says whether the policy fits what it was trained on to
the precision the task needs. The same pass scores the locomotion flags (the first chunk step's most likely
class): ``flag_recall``, the share of the steps labelled with a step or a turn (a non-zero s_x, s_y or s_psi)
given that flag, and ``false_moves``, the share of the steps labelled 0 given one. Prints one JSON object.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "src"))

HANDS = ("left_grasp", "right_grasp")


class HandKinematics:
    """Grasp-site positions (pelvis frame) of the two hands for arm joint vectors in the policy's layout."""

    def __init__(self, robot: str, arm_joints: list[str]):
        import mujoco

        from wbvla_cli.robots import registry
        from wbvla_cli.robots.model import compile_robot

        self.mj = mujoco
        self.m = compile_robot(registry.get(robot))
        self.d = mujoco.MjData(self.m)
        self.adr = [int(self.m.joint(j).qposadr[0]) for j in arm_joints]
        self.sites = [self.m.site(s).id for s in HANDS]

    def hands(self, q: np.ndarray) -> np.ndarray:
        """(2, 3) grasp-site positions for arm joints ``q`` (14,), every other joint at its model default."""
        self.d.qpos[:] = self.m.qpos0
        self.d.qpos[self.adr] = q
        self.mj.mj_kinematics(self.m, self.d)
        return np.stack([self.d.site_xpos[s].copy() for s in self.sites])

    def error(self, q_a: np.ndarray, q_b: np.ndarray) -> np.ndarray:
        """(2,) distance per hand between the hands that arm targets ``q_a`` and ``q_b`` give."""
        return np.linalg.norm(self.hands(q_a) - self.hands(q_b), axis=1)


def closing_steps(grip: np.ndarray) -> list[int]:
    """Steps at which some gripper goes from open to closed."""
    g = grip > 0.5
    return (np.flatnonzero(g[1:].any(1) & ~g[:-1].any(1)) + 1).tolist()


def measure(run: str, stores: list[str], clips: int, split: str) -> dict:
    import torch

    from wbvla_cli.contracts import ARM_DOF
    from wbvla_cli.finetune.data import load
    from wbvla_cli.finetune.policy import FinetunedPolicy

    pol = FinetunedPolicy.load(run)
    demos = load(stores)
    fk = HandKinematics(demos.robot, list(pol.meta["action_layout"]["arm"]))
    out: dict[str, dict] = {}
    for c in range(len(demos.frames)):
        task = demos.task[c]
        row = out.setdefault(task, {"clips": 0, "mean_m": [], "p90_m": [], "at_closing_m": [], "moves": [0, 0],
                                    "stands": [0, 0]})  # fmt: skip
        if demos.split[c] != split or row["clips"] >= clips:
            continue
        text = torch.from_numpy(pol.tokenizer([demos.instruction[c]]))
        errs = []
        for t in range(len(demos.frames[c])):
            s_t = ((demos.state[c][t] - pol.s_mean) / pol.s_std)[pol.cols]
            if pol.time_state:
                s_t = np.append(s_t, np.float32((t / demos.fps[c] - pol.t_mean) / pol.t_std))
            s = torch.from_numpy(s_t.astype(np.float32))[None]
            img = torch.from_numpy(np.array(demos.frames[c][t], dtype=np.uint8))[None]
            with torch.no_grad():
                reg, _, flags, _ = pol.actor(img, text, s if pol.meta["use_state"] else None)
            pred = reg[0, 0].numpy() * pol.r_std + pol.r_mean
            label, chosen = demos.flags[c][t], flags[0, 0].argmax(-1).numpy()
            moving = label != 1  # class 1 is 0: no step, no turn
            row["moves"][0] += int((chosen == label)[moving].sum())
            row["moves"][1] += int(moving.sum())
            row["stands"][0] += int((chosen != 1)[~moving].sum())
            row["stands"][1] += int((~moving).sum())
            errs.append(fk.error(pred[:ARM_DOF], demos.reg[c][t][:ARM_DOF]))
        e = np.array(errs)
        row["clips"] += 1
        row["mean_m"].append(round(float(e.mean()), 4))
        row["p90_m"].append(round(float(np.percentile(e, 90)), 4))
        row["at_closing_m"] += [[round(float(x), 4) for x in e[t]] for t in closing_steps(demos.grip[c])]
    for row in out.values():
        (hit, moves), (false, stands) = row.pop("moves"), row.pop("stands")
        row["flag_recall"] = round(hit / moves, 4) if moves else None
        row["moving_labels"] = moves
        row["false_moves"] = round(false / stands, 4) if stands else None
    return {"run": str(run), "split": split, "tasks": {k: v for k, v in out.items() if v["clips"]}}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run")
    ap.add_argument("stores", nargs="+")
    ap.add_argument("--clips", type=int, default=3, help="clips per task")
    ap.add_argument("--split", default="train", choices=("train", "val"))
    ap.add_argument("--out", type=Path)
    a = ap.parse_args(argv)
    from wbvla_cli.errors import WbvlaError

    try:
        res = measure(a.run, a.stores, a.clips, a.split)
    except WbvlaError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    if a.out:
        from wbvla_cli.fsutil import write_json

        write_json(a.out, res)  # a temporary name, renamed at the end
    print(json.dumps(res, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
