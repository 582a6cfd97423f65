"""The commanded stance height h* of the scripted operator and of finetuned policies in the two squatting
tasks (box-loading episode 0 and bag-packing episode 1 of seed 0, kinematic executor).

    python examples/height_trace_figure.py OUT.png LABEL=RUN [LABEL=RUN ...]

The figure behind docs/vla.md's "The pelvis height in s_t" (docs/figures/finetune_height.png): with the
measured pelvis height in s_t the policy holds h* where the pelvis already is; without it, it squats.
"""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from finetune_stall_figure import policy_items, trace_rows  # noqa: E402

EPISODES = (("box-loading", 0), ("bag-packing", 1))


def main(out: str, runs: list[str]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    items = policy_items(runs)
    fig, axes = plt.subplots(1, len(EPISODES), figsize=(11, 3.6), sharey=True)
    for ax, (task, episode) in zip(axes, EPISODES, strict=True):
        for label, make, privileged in items:
            rows, r = trace_rows(make, privileged, task, episode)
            why = "success" if r.success else r.reason.split(": ")[1] if ": " in r.reason else r.reason
            ax.plot(rows[:, 0], rows[:, 7], label=f"{label}: {why}")
        ax.set_title(f"{task}, episode {episode} of seed 0, kinematic executor", fontsize=9)
        ax.set_xlabel("time since the instruction (s)")
        ax.legend(fontsize=7, loc="lower right")
    axes[0].set_ylabel("commanded stance height h* (m)")
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    print("wrote", out)


if __name__ == "__main__":
    if len(sys.argv) < 2:
        sys.exit("usage: python examples/height_trace_figure.py OUT.png LABEL=RUN [LABEL=RUN ...]")
    main(sys.argv[1], sys.argv[2:])
