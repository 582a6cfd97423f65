"""What a finetuned policy thinks of walking: the ensembled flag probabilities of every tick, and flags sampled
from them instead of the most likely class.

    python examples/flag_probe.py OUT.npz MODE eval-sim --metric tasks --policy RUN ...
    python examples/flag_probe.py --summary OUT.npz

runs ``wbvla eval-sim ...`` with every finetuned policy's tick logged to OUT.npz (per episode: the instruction,
the flag probabilities (T, 3 axes, 3 classes -1/0/+1), the gripper probabilities and the executed flags).
MODE ``argmax`` executes as shipped; ``sampleK`` draws each axis's flag from its ensembled probabilities and
holds a new flag for K ticks (K = 1: a fresh draw every tick). ``--summary`` prints, per episode, the ticks each
axis walked, the ticks where a flag was 15-50 % likely but not taken, and the mean and largest probability of
a flag. The measurement behind docs/vla.md's "Sampling the flags"; the policy artifact is not changed.
"""

from __future__ import annotations

import atexit
import sys

import numpy as np


def summary(path: str) -> None:
    z = np.load(path)
    for i, text in enumerate(z["instr"]):
        p, f = z[f"p{i}"], z[f"f{i}"]
        if len(p) == 0:
            continue
        flag = 1.0 - p[:, :, 1]  # the probability of a flag (either sign), per axis
        unsure = ((flag > 0.15) & (flag < 0.5)).sum(0)
        print(f"episode {i} ({str(text)[:32]}...) {len(p) / 10:.1f} s: walked x/y/yaw {(f != 0).sum(0).tolist()} "
              f"ticks, unsure {unsure.tolist()}, p(flag) mean {np.round(flag.mean(0), 2).tolist()} "
              f"max {np.round(flag.max(0), 2).tolist()}")  # fmt: skip


def probe(out: str, mode: str) -> None:
    from wbvla_cli.finetune import policy as P

    hold = int(mode[6:] or 1) if mode.startswith("sample") else 0
    if mode != "argmax" and hold < 1:
        sys.exit(f"mode {mode!r}: argmax or sampleK (K >= 1)")
    log: list[dict[str, list]] = []
    rng = np.random.default_rng(0)
    reset, decode, act_chunk = P.FinetunedPolicy.reset, P.FinetunedPolicy._action, P.FinetunedPolicy.act_chunk

    def logged_reset(self, start):
        reset(self, start)
        log.append({"instr": [start.instruction], "p": [], "g": [], "f": []})
        self._held, self._left = np.zeros(3), np.zeros(3, dtype=int)

    def logged_act_chunk(self, obs):
        self._tick = True  # act_chunk decodes the tick's ensembled action first, then the raw chunk
        return act_chunk(self, obs)

    def logged_decode(self, r, pg, pr, ph=None):
        action = decode(self, r, pg, pr, ph)
        if not self._tick:
            return action
        self._tick = False
        for ax in range(3 if hold else 0):
            if self._left[ax] > 0:
                self._left[ax] -= 1
            else:
                c = float(rng.choice(3, p=pr[ax] / pr[ax].sum()) - 1)
                if c != self._held[ax]:
                    self._held[ax], self._left[ax] = c, hold - 1
            action.command[ax] = self._held[ax]
        log[-1]["p"].append(pr)
        log[-1]["g"].append(pg)
        log[-1]["f"].append(action.command[:3].copy())
        return action

    def dump() -> None:
        arrays = {"instr": np.array([e["instr"][0] for e in log])}
        for i, e in enumerate(log):
            for k in ("p", "g", "f"):
                arrays[f"{k}{i}"] = np.array(e[k])
        np.savez(out, **arrays)

    atexit.register(dump)
    P.FinetunedPolicy.reset = logged_reset  # type: ignore[method-assign]
    P.FinetunedPolicy.act_chunk = logged_act_chunk  # type: ignore[method-assign]
    P.FinetunedPolicy._action = logged_decode  # type: ignore[method-assign]


if __name__ == "__main__":
    if len(sys.argv) == 3 and sys.argv[1] == "--summary":
        summary(sys.argv[2])
        sys.exit(0)
    if len(sys.argv) < 4:
        sys.exit(
            "usage: python examples/flag_probe.py OUT.npz argmax|sampleK eval-sim ARGS... | --summary OUT.npz"
        )
    probe(sys.argv[1], sys.argv[2])
    from wbvla_cli.cli.app import main

    sys.argv = ["wbvla", *sys.argv[3:]]
    main()
