"""How far a policy's episodes got, per task: the task-suite episodes of one or more `eval-sim --metric tasks`
runs pooled per label, each episode put in the furthest class it reached (never reached the object, a hand
within the grasp radius but no grasp, a grasp held but the subgoal not completed, the first subgoal done, both).

    python examples/progress_figure.py OUT.png LABEL=EVAL_RUN [LABEL=EVAL_RUN ...]

A label given twice pools its runs (two training seeds, say). The figure behind docs/vla.md's conv-stem section
(docs/figures/finetune_progress.png).
"""

from __future__ import annotations

import json
import sys
from collections import Counter, defaultdict
from pathlib import Path

CLASSES = ("never reached", "missed grasp", "held, not completed", "first subgoal", "both subgoals", "other")
COLOURS = ("#d9d9d9", "#fdae6b", "#fd8d3c", "#74c476", "#238b45", "#9e9ac8")


def episode_class(ep: dict) -> str:
    done = [s["success"] for s in ep["subgoals"].values()]
    if done and all(done):
        return "both subgoals"
    if done and done[0]:
        return "first subgoal"
    reason = ep.get("reason") or ""
    for c in CLASSES[:3]:
        if c in reason:
            return c
    return "other"  # a fall, an out-of-range action


def main(argv: list[str]) -> int:
    if len(argv) < 2 or any("=" not in a for a in argv[1:]):
        print("usage: progress_figure.py OUT.png LABEL=EVAL_RUN [LABEL=EVAL_RUN ...]", file=sys.stderr)
        return 2
    counts: dict[str, dict[str, Counter]] = defaultdict(lambda: defaultdict(Counter))
    labels: list[str] = []
    for arg in argv[1:]:
        label, run = arg.split("=", 1)
        path = Path(run) / "episodes.jsonl"
        if not path.is_file():
            print(f"error: {run}: no episodes.jsonl (an eval-sim --metric tasks run?)", file=sys.stderr)
            return 2
        labels += [label] if label not in labels else []
        for line in path.read_text().splitlines():
            ep = json.loads(line)
            counts[ep["task"]][label][episode_class(ep)] += 1
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    tasks = sorted(counts)
    fig, axes = plt.subplots(1, len(tasks), figsize=(3.2 * len(tasks), 3.6), sharey=True, squeeze=False)
    for ax, task in zip(axes[0], tasks, strict=True):
        for i, label in enumerate(labels):
            c = counts[task][label]
            total, bottom = sum(c.values()) or 1, 0.0
            for cls, col in zip(CLASSES, COLOURS, strict=True):
                share = c[cls] / total
                ax.bar(i, share, bottom=bottom, color=col, edgecolor="white",
                       label=cls if (task == tasks[0] and i == 0) else None)  # fmt: skip
                bottom += share
        ax.set_xticks(range(len(labels)), labels, rotation=20)
        ax.set_title(task)
    axes[0, 0].set_ylabel("share of episodes")
    fig.legend(loc="lower center", ncol=len(CLASSES), fontsize=8, frameon=False)
    fig.tight_layout(rect=(0, 0.08, 1, 1))
    fig.savefig(argv[0], dpi=110)
    print(argv[0])
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
