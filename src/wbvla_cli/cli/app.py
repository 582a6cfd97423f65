"""The `wbvla` entry point: registers one subcommand per pipeline stage and turns user errors into one line."""

from __future__ import annotations

import os
import sys

import typer

# headless rendering unless the user chose a GL backend (MuJoCo picks it on first import)
os.environ.setdefault("MUJOCO_GL", "egl")

from wbvla_cli import __version__
from wbvla_cli.cli import collect as collect_cmd
from wbvla_cli.cli import evalsim as evalsim_cmd
from wbvla_cli.cli import finetune as finetune_cmd
from wbvla_cli.cli import lam as lam_cmd
from wbvla_cli.cli import lmo as lmo_cmd
from wbvla_cli.cli import robots as robots_cmd
from wbvla_cli.cli import serve as serve_cmd
from wbvla_cli.cli import sim as sim_cmd
from wbvla_cli.cli import vla as vla_cmd
from wbvla_cli.errors import WbvlaError

app = typer.Typer(
    name="wbvla",
    help="WholeBodyVLA toolkit: egocentric data, latent actions, VLA, LMO controller, MuJoCo evaluation, serving.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)


def _version(value: bool) -> None:
    if value:
        typer.echo(f"wbvla {__version__}")
        raise typer.Exit()


@app.callback()
def _root(
    version: bool = typer.Option(
        False, "--version", callback=_version, is_eager=True, help="Print the version."
    ),
) -> None:
    """WholeBodyVLA toolkit. Each subcommand is one pipeline stage writing a run directory."""


app.command("robots", help="List the registered robots (or describe one).")(robots_cmd.robots)
app.command("sim", help="Simulate a robot standing and squatting under PD; writes an MP4 and a CoM plot.")(
    sim_cmd.sim
)
app.command(
    "collect-ego",
    help="Egocentric video (files, a camera, synthetic MuJoCo renders) or AgiBot World into a clip store.",
)(collect_cmd.collect_ego)
app.command(
    "train-lam",
    help="Train a VQ-VAE latent action model (loco, mani or shared) on clip stores; runs under torchrun.",
)(lam_cmd.train_lam)
app.command(
    "rrg", help="Relative Reconstruction Gain of LAMs against the copy-last-frame baseline, per primitive."
)(lam_cmd.rrg)
app.command(
    "pretrain-vla",
    help="Pretrain the VLA: predict the latent actions of the LAMs (c_mani, c_loco) from head RGB and instruction.",
)(vla_cmd.pretrain_vla)
app.command(
    "finetune",
    help="Finetune the VLA on task demonstrations: LoRA plus the action decoder to arm joints and the LMO command.",
)(finetune_cmd.finetune)
app.command(
    "train-lmo",
    help="Train the LMO lower-body controller with PPO (rsl-rl); exports ONNX, TorchScript and a sidecar.",
)(lmo_cmd.train_lmo)
app.command(
    "eval-sim",
    help="Evaluate with the paper's MuJoCo protocols: locomotion accuracy or CoM sway of controllers "
    "(--metric accuracy|coms), or closed-loop task success of task policies (--metric tasks).",
)(evalsim_cmd.eval_sim)
app.command(
    "serve",
    help="Serve the finetuned VLA over ZeroMQ (--role vla), or run the 50 Hz robot side against it (--role robot).",
)(serve_cmd.serve)
app.command(
    "arm-motion",
    help="Write the built-in arm-motion clip library, or task demos' arm trajectories, in the aligned_joints.h5 layout.",
)(lmo_cmd.arm_motion)


# the subcommands whose repeatable options take several values after one flag (a shell glob)
_MULTI_VALUE: dict[str, set[str]] = {
    str(c.name): getattr(c.callback, "multi_value_flags", set()) for c in app.registered_commands
}


def _expand(argv: list[str]) -> list[str]:
    """``wbvla collect-ego --video a.mp4 b.mp4`` -> one ``--video`` per value (see expand_multi_values)."""
    from wbvla_cli.cli.common import expand_multi_values

    for i, tok in enumerate(argv):
        if tok in _MULTI_VALUE:
            return argv[: i + 1] + expand_multi_values(argv[i + 1 :], _MULTI_VALUE[tok])
        if not tok.startswith("-"):
            break
    return argv


def main(argv: list[str] | None = None) -> None:
    os.environ.setdefault("MUJOCO_GL", "egl")
    args = _expand(list(sys.argv[1:] if argv is None else argv))
    try:
        rc = app(args=args, prog_name="wbvla", standalone_mode=False)
    except WbvlaError as e:
        print(f"error: {e}", file=sys.stderr)
        sys.exit(e.exit_code)
    except KeyboardInterrupt:
        print("error: interrupted", file=sys.stderr)
        sys.exit(130)
    except Exception as e:
        # typer's usage errors (bad option value, unknown option) carry format_message and exit_code
        if hasattr(e, "format_message") and hasattr(e, "exit_code"):
            msg = " ".join(str(e.format_message()).split())
            print(f"error: {msg}", file=sys.stderr)
            sys.exit(int(e.exit_code) or 2)
        if isinstance(e, (typer.Abort, EOFError)):
            print("error: aborted", file=sys.stderr)
            sys.exit(1)
        raise
    sys.exit(rc if isinstance(rc, int) else 0)
