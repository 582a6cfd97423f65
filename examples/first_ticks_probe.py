"""What a finetuned policy says at the first ticks of its own demonstrations, teacher-forced.

    python examples/first_ticks_probe.py RUN STORE [STORE ...] [--ticks 4] [--split train] [--task T]

Each clip of the stores (of ``--split``, of ``--task`` if given) is fed to the policy frame by frame exactly
as the robot would feed it (head image, joints, pelvis height, the clock from the recording's timestamps,
the clip's instruction; a ``--command-state`` policy's sums are the operator's flags so far), without
executing anything, and the chunk's first flag probabilities are compared
with the flags the operator gave at the first ``--ticks`` ticks. Prints one JSON object: per tick and axis
(x, y, yaw) the share of clips whose operator gave a flag there, the policy's mean probability of the
operator's flag on those clips, and the share on which its most likely class is the operator's. The
measurement behind docs/vla.md's "A clock for the first ticks": a policy that cannot tell tick 0 from tick 1
gives a one-tick step the probability of the steps it shares a view with.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "src"))


def probe(run: str, stores: list[str], ticks: int, split: str, task: str | None) -> dict:
    from wbvla_cli.contracts import FLAG_AXES, EpisodeStart, Proprioception, RobotObservation
    from wbvla_cli.data.store import ClipStore
    from wbvla_cli.errors import ConfigError
    from wbvla_cli.finetune.policy import FinetunedPolicy

    pol = FinetunedPolicy.load(run)
    r = pol.robot
    arm = np.array([list(r.actuated_joints).index(j) for j in r.arms])
    given = np.zeros((ticks, 3))  # clips whose operator gave a flag at this tick, per axis
    p_sum, hit = np.zeros((ticks, 3)), np.zeros((ticks, 3))
    clips = 0
    for path in stores:
        with ClipStore(path) as st:
            for ci, clip in enumerate(st.clips):
                if clip.domain != "task" or clip.split != split:
                    continue
                attrs = st.segment_attrs(ci)
                if task and attrs.get("task") != task:
                    continue
                arrays = {k: st.per_frame(ci, k) for k in ("joint_pos", "joint_vel", "base_quat",
                                                            "stance_height", "timestamps", "loco_command")}  # fmt: skip
                if any(v is None for v in arrays.values()):
                    raise ConfigError(f"store {st.path}: clip {clip.clip_id} is not a teleop demonstration")
                frames = np.asarray(st.frames(ci))
                text = str(clip.instruction or attrs.get("instruction", ""))
                q = np.asarray(arrays["joint_pos"], np.float64)
                pol.reset(EpisodeStart(text, r.name, tuple(r.arms), q[0, arm], np.full(len(arm), -np.pi),
                                       np.full(len(arm), np.pi), float(np.asarray(arrays["stance_height"])[0]),
                                       frames.shape[1]))  # fmt: skip
                t0 = float(arrays["timestamps"][0])
                n = min(ticks, len(frames))
                for t in range(n):
                    proprio = Proprioception(q[t], np.asarray(arrays["joint_vel"][t], np.float64),
                                             np.asarray(arrays["base_quat"][t], np.float64),
                                             float(arrays["stance_height"][t]))  # fmt: skip
                    obs = RobotObservation(float(arrays["timestamps"][t]) - t0, frames[t], proprio, text)
                    probs = pol.predict(obs)[2][0]  # (3 axes, 3 classes -1/0/+1) for this tick
                    label = (
                        np.clip(np.round(np.asarray(arrays["loco_command"][t][:3])), -1, 1).astype(int) + 1
                    )
                    pol.commanded += label - 1  # teacher-forced: the operator's flags are what was executed
                    for ax in range(3):
                        if label[ax] != 1:
                            given[t, ax] += 1
                            p_sum[t, ax] += probs[ax, label[ax]]
                            hit[t, ax] += float(np.argmax(probs[ax]) == label[ax])
                clips += 1
    if clips == 0:
        raise ConfigError(f"no {split} demonstration clips{f' of {task}' if task else ''} in the stores")
    out = {"run": run, "clips": clips, "split": split, "ticks": []}
    for t in range(ticks):
        row = {}
        for ax, name in enumerate(FLAG_AXES):
            k = given[t, ax]
            row[name] = {"operator_flag_share": round(k / clips, 3),
                         "p_operator_flag": round(p_sum[t, ax] / k, 3) if k else None,
                         "argmax_agrees": round(hit[t, ax] / k, 3) if k else None}  # fmt: skip
        out["ticks"].append(row)
    return out


def main() -> None:
    from wbvla_cli.errors import WbvlaError

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run")
    ap.add_argument("stores", nargs="+")
    ap.add_argument("--ticks", type=int, default=4)
    ap.add_argument("--split", default="train")
    ap.add_argument("--task", default=None)
    a = ap.parse_args()
    if a.ticks < 1:
        sys.exit("error: --ticks must be at least 1")
    try:
        print(json.dumps(probe(a.run, a.stores, a.ticks, a.split, a.task)))
    except WbvlaError as e:
        sys.exit(f"error: {e}")


if __name__ == "__main__":
    main()
