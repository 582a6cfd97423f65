"""`wbvla serve`: the VLA policy server (``--role vla``) and the robot side (``--role robot``) over ZeroMQ.

    wbvla serve --policy RUN [--bind tcp://127.0.0.1:5555]                 # the VLA side, until Ctrl-C
    wbvla serve --policy RUN --sim TASK [--episodes N]                     # both sides in one process
    wbvla serve --role robot --connect tcp://HOST:5555 --sim TASK          # the robot side, lock-step episodes
    wbvla serve --role robot --connect tcp://HOST:5555 --sim TASK --realtime --seconds 20 --watchdog-ms 100

With ``--sim`` the lock-step mode runs ``eval-sim --metric tasks`` with the policy across the wire (the same
episode record, video and success as in process); ``--realtime`` runs the 50 Hz loop with its watchdog on the
simulated robot and prints the loop's statistics. A network bind needs the shared secret in
WBVLA_SERVE_SECRET (both sides); loopback needs none.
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
    json_out: bool = typer.Option(False, "--json", help="Print the result as one JSON line."),
) -> None:
    """Serve the VLA to a robot over ZeroMQ, or run the robot side against a server."""
    from wbvla_cli.serve.client import secret_from_env

    if controller:
        executor = controller if controller.startswith("lmo:") else f"lmo:{controller}"
    secret = secret_from_env()
    if role not in ("vla", "robot"):
        raise ConfigError(f"--role must be vla or robot (got {role!r})")
    if role == "robot":
        if not sim:
            raise ConfigError("--role robot needs --sim TASK here (the simulated robot); a real robot plugs its own "
                              "Robot into wbvla_cli.serve.robot.RobotLoop")  # fmt: skip
        _robot(connect, sim, executor, episodes, realtime, seconds, watchdog_ms, runs_root, seed, json_out)
        return
    if not policy:
        raise ConfigError("--role vla needs --policy RUN (a finetune run)")
    from wbvla_cli.finetune.policy import FinetunedPolicy
    from wbvla_cli.serve.server import PolicyServer

    server = PolicyServer(FinetunedPolicy.load(policy), "tcp://127.0.0.1:0" if sim else bind, secret)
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

    from wbvla_cli.serve.client import PolicyClient, secret_from_env
    from wbvla_cli.serve.robot import RobotLoop
    from wbvla_cli.serve.sim_robot import SimRobot

    meta = fetch_meta(connect)
    robot = SimRobot(sim, executor, seed=seed, image_size=int(meta["image_size"]))
    client = PolicyClient(connect, secret_from_env(), timeout_ms=500)
    log = None if json_out else (lambda s: typer.echo(s, err=True))
    try:
        stats = RobotLoop(robot, client, watchdog_ms / 1e3, log=log).run(
            seconds, until=lambda: robot.finished
        )
    finally:
        robot.close()
        client.close()
    p = np.asarray(stats.periods_ms) if stats.periods_ms else np.zeros(1)
    out = {"task": sim, "executor": executor, "seconds": len(stats.periods_ms) / 50.0, "replies": stats.replies,
           "link_errors": stats.link_errors, "stand_ticks": stats.stand_ticks, "subgoals_reached": robot.done,
           "fell": robot.fell, "period_ms_p50": round(float(np.percentile(p, 50)), 3),
           "period_jitter_ms_p99": round(float(np.percentile(np.abs(p - 20.0), 99)), 3),
           "events": [e for _, e in stats.events][:20]}  # fmt: skip
    typer.echo(json.dumps(out) if json_out else "\n".join(f"{k}: {v}" for k, v in out.items()))
