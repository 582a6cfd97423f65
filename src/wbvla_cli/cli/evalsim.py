"""`wbvla eval-sim`: the paper's MuJoCo locomotion-accuracy and CoM-sway protocols (App. B.4, Table 4), and
closed-loop task success on the simulated task suite (Table 2 protocol, App. B.3)."""

from __future__ import annotations

from pathlib import Path

from wbvla_cli.cli.common import stage_command
from wbvla_cli.evaluation.stage import EvalSimStage
from wbvla_cli.stage import Option

eval_sim = stage_command(
    EvalSimStage(),
    [
        Option("metric", "--metric", "accuracy, coms or tasks."),
        Option(
            "policies",
            "--policy",
            "accuracy/coms: stand, x2-lmo, x2-velocity, a train-lmo run, an export dir or policy.json. "
            "tasks: scripted, python:MODULE:FACTORY or a finetune run. Repeatable.",
        ),  # fmt: skip
        Option("tasks.task", "--task", "tasks: bag-packing, box-loading, cart-pushing, pick-place or all."),
        Option("tasks.variant", "--variant", "tasks: the task variant (default)."),
        Option("tasks.executor", "--executor", "tasks: kinematic (default) or lmo:RUN."),
        Option("tasks.episodes", "--episodes", "tasks: episodes per task."),
        Option("tasks.videos", "--videos", "tasks: episodes per task recorded as MP4 (default 1)."),
        Option(
            "tasks.size", "--size", "tasks: head-camera side in px given to image policies (default 128)."
        ),
        Option(
            "tasks.flag_prior",
            "--flag-prior",
            "tasks: a finetune run's flags decoded with a prior toward moving, B[:onset|:first] "
            "(e.g. 3.0:first; default: the plain argmax). docs/vla.md.",
        ),  # fmt: skip
        Option("trials", "--trials", "accuracy/coms: trials per table cell."),
        Option("robot", "--robot", "Robot for built-in policies (x2 default)."),
        Option(
            "arm_motion",
            "--arm-motion",
            "aligned_joints.h5-layout arm clips (coms; default: built in).",
            type=Path,
        ),  # fmt: skip
        Option("threads", "--threads", "Simulation threads (tasks: the policies' torch threads)."),
        Option(
            "backend", "--backend", "accuracy/coms: mujoco (C, CPU threads; default) or warp (MuJoCo Warp)."
        ),
    ],
)
