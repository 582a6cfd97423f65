"""`wbvla sim`: stand and squat a robot under PD in the batched simulator (the foundation's demo)."""

from __future__ import annotations

from wbvla_cli.cli.common import stage_command
from wbvla_cli.sim.standsquat import SimStage
from wbvla_cli.stage import Option

sim = stage_command(
    SimStage(),
    [
        Option("robot", "--robot", "x2 (default), g1, or a robot spec YAML."),
        Option("motion", "--motion", "stand, squat or stand-squat."),
        Option("num_envs", "--num-envs", "Environments simulated together."),
        Option("threads", "--threads", "Simulation threads (--backend mujoco)."),
        Option(
            "backend", "--backend", "mujoco (C MuJoCo, CPU threads) or warp (MuJoCo Warp: CUDA, else CPU)."
        ),
        Option("stand_s", "--stand-seconds", "Standing phase (s)."),
        Option("squat_drop_m", "--squat-drop", "Pelvis drop of the squat (m)."),
        Option("randomize", "--randomize/--no-randomize", "Mild domain randomisation per env."),
        Option("video", "--video/--no-video", "Render the head-camera MP4."),
        Option("video_size", "--video-size", "Square video side (px)."),
    ],
)
