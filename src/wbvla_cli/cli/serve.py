"""`wbvla serve`: the VLA policy server (``--role vla``) and the robot side (``--role robot``) over ZeroMQ.

    wbvla serve --policy RUN [--bind tcp://127.0.0.1:5555]                 # the VLA side, until Ctrl-C
    wbvla serve --policy RUN --sim TASK [--episodes N]                     # both sides in one process
    wbvla serve --role robot --connect tcp://HOST:5555 --sim TASK          # the robot side, lock-step episodes
    wbvla serve --role robot --connect tcp://HOST:5555 --sim TASK --realtime --seconds 20 --watchdog-ms 100

With ``--sim`` the lock-step mode runs ``eval-sim --metric tasks`` with the policy across the wire (the same
episode record, video and success as in process); ``--realtime`` runs the 50 Hz loop with its watchdog on the
simulated robot and prints the loop's statistics. With ``--controller NAME`` the realtime loop drives the legs
itself through the exported LMO policy (ONNX Runtime, no torch or MuJoCo in that code), the simulated world
standing in for the robot's joints only. A network bind needs the shared secret in
WBVLA_SERVE_SECRET (both sides) or CURVE keys (``--curve DIR``, made by ``--curve-keygen DIR``: encryption and
a list of the robots' public keys the server accepts); loopback needs neither.
"""

from __future__ import annotations

import json
import threading

import typer

from wbvla_cli.errors import ConfigError


def serve(
    policy: str = typer.Option(None, "--policy", help="--role vla: a finetune run."),
    role: str = typer.Option("vla", "--role", help="vla (the policy server) or robot (the 50 Hz side)."),
    bind: str = typer.Option("tcp://127.0.0.1:5555", "--bind", help="--role vla: where to listen."),
    connect: str = typer.Option("tcp://127.0.0.1:5555", "--connect", help="--role robot: the policy server."),
    sim: str = typer.Option(
        None, "--sim", help="A task of the suite as the robot (bag-packing, ..., or all)."
    ),
    executor: str = typer.Option("kinematic", "--executor", help="--sim: kinematic or lmo:CONTROLLER."),
    controller: str = typer.Option(None, "--controller", help="--role robot: the LMO controller (lmo:NAME)."),
    episodes: int = typer.Option(1, "--episodes", help="--sim: episodes per task (lock-step)."),
    realtime: bool = typer.Option(
        False, "--realtime", help="--role robot --sim: the 50 Hz loop in real time."
    ),
    seconds: float = typer.Option(20.0, "--seconds", help="--realtime: how long the loop runs."),
    watchdog_ms: float = typer.Option(
        100.0, "--watchdog-ms", help="Safe stand this long past a due command."
    ),
    runs_root: str = typer.Option("runs", "--runs-root", help="Where the --sim episode records go."),
    seed: int = typer.Option(0, "--seed", help="--sim: the scenes' seed."),
    curve: str = typer.Option(
        None,
        "--curve",
        help="A CURVE key directory (both sides; or WBVLA_SERVE_CURVE): encrypted, keys checked.",
    ),
    curve_keygen: str = typer.Option(
        None, "--curve-keygen", help="Create a CURVE key directory (server and one robot) and exit."
    ),
    flag_prior: str = typer.Option(
        None,
        "--flag-prior",
        help="--role vla: the flags decoded with a prior toward moving, B[:onset|:first].",
    ),
    json_out: bool = typer.Option(False, "--json", help="Print the result as one JSON line."),
) -> None:
    """Serve the VLA to a robot over ZeroMQ, or run the robot side against a server."""
    import os

    from wbvla_cli.serve import curve as C
    from wbvla_cli.serve.client import secret_from_env

    if curve_keygen:
        made = C.keygen(curve_keygen)
        typer.echo(json.dumps(made) if json_out else "\n".join(f"{k}: {v}" for k, v in made.items()))
        return
    if curve:
        if not os.path.isdir(curve):
            raise ConfigError(f"--curve {curve}: not a directory (make one with --curve-keygen DIR)")
        os.environ[C.CURVE_ENV] = curve  # the clients made below (and eval-sim's zmq: policy) read it
    curve_dir = C.curve_from_env()

    if controller:
        executor = controller if controller.startswith("lmo:") else f"lmo:{controller}"
    secret = secret_from_env()
    if role not in ("vla", "robot"):
        raise ConfigError(f"--role must be vla or robot (got {role!r})")
    if role == "robot":
        if flag_prior:
            raise ConfigError("--flag-prior goes with --role vla (the policy server decodes the flags)")
        if not sim:
            raise ConfigError("--role robot needs --sim TASK here (the simulated robot); a real robot plugs its "
                              "joints into wbvla_cli.serve.lmo_robot.LmoRobot under wbvla_cli.serve.robot.RobotLoop")  # fmt: skip
        _robot(connect, sim, executor, episodes, realtime, seconds, watchdog_ms, runs_root, seed, json_out)
        return
    if not policy:
        raise ConfigError("--role vla needs --policy RUN (a finetune run)")
    from wbvla_cli.finetune.policy import FinetunedPolicy, parse_flag_prior
    from wbvla_cli.serve.server import PolicyServer

    if flag_prior:
        parse_flag_prior(flag_prior)  # before the policy loads
    vla = FinetunedPolicy.load(policy)
    vla.set_flag_prior(flag_prior)
    server = PolicyServer(vla, "tcp://127.0.0.1:0" if sim else bind, secret, curve=curve_dir)
    if not sim:
        typer.echo(f"serving {policy} on {server.endpoint} (Ctrl-C stops)", err=True)
        try:
            server.serve()
        except KeyboardInterrupt:
            pass
        finally:
            server.close()
        return
    stop = threading.Event()
    t = threading.Thread(target=server.serve, kwargs={"stop": stop}, daemon=True)
    t.start()
    try:
        _robot(
            server.endpoint,
            sim,
            executor,
            episodes,
            realtime,
            seconds,
            watchdog_ms,
            runs_root,
            seed,
            json_out,
        )
    finally:
        stop.set()
        t.join(timeout=2.0)
        server.close()


def _robot(connect: str, sim: str, executor: str, episodes: int, realtime: bool, seconds: float, watchdog_ms: float,
           runs_root: str, seed: int, json_out: bool) -> None:  # fmt: skip
    from wbvla_cli.serve.client import fetch_meta

    if not realtime:  # the protocol's episodes, through the wire
        from wbvla_cli.cli.app import main

        args = ["eval-sim", "--metric", "tasks", "--task", sim, "--policy", f"zmq:{connect}", "--executor",
                executor, "--episodes", str(episodes), "--runs-root", runs_root, "--seed", str(seed),
                "--name", "serve"]  # fmt: skip
        meta = fetch_meta(connect)
        args += ["--size", str(meta["image_size"])]
        main([*args, *(["--json"] if json_out else [])])
        return
    import numpy as np

    from wbvla_cli.serve.client import connect_from_env
    from wbvla_cli.serve.robot import RobotLoop
    from wbvla_cli.serve.sim_robot import SimRobot

    meta = fetch_meta(connect)
    size = int(meta["image_size"])
    if executor.startswith("lmo:"):  # the robot side's own ONNX LMO loop, the world as the robot's joints
        from wbvla_cli.serve.sim_robot import lmo_robot

        loop_robot, robot = lmo_robot(sim, executor, seed=seed, image_size=size)
    else:
        loop_robot = robot = SimRobot(sim, executor, seed=seed, image_size=size)
    client = connect_from_env(connect, timeout_ms=500)
    log = None if json_out else (lambda s: typer.echo(s, err=True))
    try:
        stats = RobotLoop(loop_robot, client, watchdog_ms / 1e3, log=log).run(
            seconds, until=lambda: robot.finished
        )
    finally:
        robot.close()
        client.close()
    p = np.asarray(stats.periods_ms) if stats.periods_ms else np.zeros(1)
    legs = "robot-side LMO loop (ONNX Runtime)" if executor.startswith("lmo:") else "task executor"
    out = {"task": sim, "executor": executor, "legs": legs, "seconds": len(stats.periods_ms) / 50.0, "replies": stats.replies,
           "link_errors": stats.link_errors, "stand_ticks": stats.stand_ticks, "subgoals_reached": robot.done,
           "fell": robot.fell, "period_ms_p50": round(float(np.percentile(p, 50)), 3),
           "period_jitter_ms_p99": round(float(np.percentile(np.abs(p - 20.0), 99)), 3),
           "events": [e for _, e in stats.events][:50]}  # fmt: skip
    typer.echo(json.dumps(out) if json_out else "\n".join(f"{k}: {v}" for k, v in out.items()))
