"""Task policies (:class:`~wbvla_cli.contracts.TaskPolicy`): ``reset(start)``, ``act(obs) -> WholeBodyAction``,
``needs_image``.

- ``scripted``: the scripted teleoperator (:mod:`wbvla_cli.tasks.teleop`), the one privileged policy;
- ``python:MODULE:FACTORY``: any object built by ``FACTORY(task, robot)``, for methods outside wbvla; it
  sees what a robot has (a :class:`~wbvla_cli.contracts.RobotObservation`), nothing of the simulator;
- a run directory: a VLA of the ``finetune`` stage, for the robot evaluated.
"""

from __future__ import annotations

import importlib
from pathlib import Path

from wbvla_cli.errors import ConfigError

POLICY_STAGES = ("finetune",)


def is_run(spec: str) -> bool:
    """``spec`` names a run directory (a finetune run), not the operator, a factory or a policy server."""
    return not (spec == "scripted" or spec.startswith(("python:", "zmq:")))


def check(spec: str, robot_name: str, flag: str = "--policy") -> int:
    """Refuse a policy that cannot run on ``robot_name`` before anything starts; returns the head-image side
    the policy reads (0: any). ``flag``: the option the errors name (the policy given as what)."""
    if spec == "scripted" or spec.startswith("python:"):
        if spec.startswith("python:"):
            _factory(spec)
        return 0
    if spec.startswith("zmq:"):  # a policy server: its handshake says what it drives
        meta = _remote_meta(spec)
        if meta["robot"] != robot_name:
            raise ConfigError(f"{flag} {spec}: serves a policy of robot '{meta['robot']}', the task suite runs "
                              f"robot '{robot_name}'")  # fmt: skip
        return int(meta["image_size"])
    p = Path(spec)
    if not p.exists():
        from wbvla_cli.config import suggest

        if "/" not in spec:
            raise ConfigError(
                f"unknown policy '{spec}'{suggest(spec, ('scripted',))}; policies: scripted, python:MODULE:FACTORY, a finetune run"
            )
        raise ConfigError(f"{flag} {spec}: not found")
    from wbvla_cli.runs import RunInfo

    run = RunInfo.load(p)
    robot = run.config.get("robot")
    if isinstance(robot, dict):
        robot = robot.get("name")
    if robot is not None and str(robot) != robot_name:
        raise ConfigError(
            f"{flag} {p}: a policy of robot '{robot}', the task suite runs robot '{robot_name}'"
        )
    if run.stage not in POLICY_STAGES:
        raise ConfigError(
            f"{flag} {p}: a {run.stage} run, not a policy; task policies are scripted, "
            "python:MODULE:FACTORY or a finetune run"
        )
    import json

    meta = json.loads(run.artifact("policy.json").read_text())
    if meta.get("robot") != robot_name:
        raise ConfigError(
            f"{flag} {p}: a policy of robot '{meta.get('robot')}', the task suite runs robot '{robot_name}'"
        )
    return int(meta.get("image_size", 0))


def _remote_meta(spec: str) -> dict:
    from wbvla_cli.serve.client import fetch_meta

    try:
        return fetch_meta(spec[4:])
    except ConfigError as e:
        raise ConfigError(f"--policy {spec}: {e}") from None


def _factory(spec: str):
    parts = spec.split(":")
    if len(parts) != 3 or not parts[1] or not parts[2]:
        raise ConfigError(f"--policy {spec}: expected python:MODULE:FACTORY")
    try:
        mod = importlib.import_module(parts[1])
    except ImportError as e:
        raise ConfigError(f"--policy {spec}: cannot import {parts[1]} ({e})") from None
    f = getattr(mod, parts[2], None)
    if not callable(f):
        raise ConfigError(f"--policy {spec}: {parts[1]} has no callable {parts[2]}")
    return f


def make(spec: str, task, robot, flag_prior: str = ""):
    """The task policy named by ``spec``; ``flag_prior`` (a finetune run's only): its flags decoded with the
    run-time prior ``B[:onset|:first]`` (:func:`wbvla_cli.finetune.policy.parse_flag_prior`)."""
    if spec == "scripted":
        from wbvla_cli.tasks.teleop import ScriptedTeleop

        return ScriptedTeleop(task)
    if spec.startswith("python:"):
        pol = _factory(spec)(task, robot)
        for attr in ("reset", "act"):
            if not callable(getattr(pol, attr, None)):
                raise ConfigError(f"--policy {spec}: the policy has no {attr}() method")
        if getattr(pol, "privileged", False):
            raise ConfigError(f"--policy {spec}: only the scripted teleoperator may read the simulator")
        if not hasattr(pol, "needs_image"):
            pol.needs_image = True
        return pol
    if spec.startswith("zmq:"):
        from wbvla_cli.serve.remote import RemotePolicy

        return RemotePolicy(spec[4:])
    check(spec, robot.name)
    from wbvla_cli.finetune.policy import FinetunedPolicy

    pol = FinetunedPolicy.load(spec)
    pol.set_flag_prior(flag_prior)
    return pol


def input_entry(spec: str) -> dict:
    """The manifest entry of a task policy read as a parent (a run by its manifest hash)."""
    if not is_run(spec):
        return {"policy": spec}
    from wbvla_cli.runs import RunInfo

    return {**RunInfo.load(spec).as_input(), "policy": spec}
