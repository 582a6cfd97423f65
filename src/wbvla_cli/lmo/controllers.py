"""Locomotion controllers (the :class:`~wbvla_cli.contracts.LocomotionController` seam), found by name or
path; eval-sim's protocols and the task suite's ``lmo:RUN`` executor both run them.

``Controller.act(sim, command, targets) -> (targets, ok)`` writes leg (or all) PD targets for n envs given the
protocol's command (n, 4) = (v_x, v_y, w_z, h*) as commanded velocities; each controller maps it to its own
command space (an LMO policy gets the matching discrete flags). Built-in: ``stand`` (PD hold of the default
pose, ignoring commands). Exported: a shipped reference controller by name (``x2-lmo``, ``x2-velocity``),
a ``train-lmo`` run directory, an export directory or its ``policy.json``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from wbvla_cli.contracts import CRUISE_SPEED
from wbvla_cli.errors import ConfigError
from wbvla_cli.lmo.export import ExportedPolicy
from wbvla_cli.lmo.runtime import PolicyRunner, RobotState

BUILTIN = ("stand",)


class StandController:
    name = "stand"
    kind = "builtin"
    robot_name: str | None = None
    cruise = None

    def __init__(self, robot, num_envs: int):
        self.default = robot.default_vector()

    def reset(self, ids=None) -> None:
        pass

    def act(self, sim, command: np.ndarray, targets: np.ndarray):
        legs = sim.scene.robot.group_slice("legs")
        targets[:, legs] = self.default[legs]
        return targets, np.ones(len(targets), dtype=bool)


class ExportedController:
    """An exported LMO or velocity policy run through :class:`PolicyRunner`."""

    kind = "exported"

    def __init__(self, path: Path, robot, num_envs: int):
        self.policy = ExportedPolicy(path)
        self.runner = PolicyRunner(self.policy, robot, num_envs)
        meta = self.policy.meta
        self.name = str(meta["controller"])
        self.robot_name = meta["robot"]
        cs = meta["command_space"]
        self.mode = cs["mode"]
        self.cruise = np.array(cs.get("cruise", CRUISE_SPEED), dtype=np.float64)
        self.control_rate = float(meta["control_rate_hz"])
        self.physics_dt = float(meta["physics_dt"])
        self.decimation = int(meta["decimation"])
        self.path = self.policy.dir

    def reset(self, ids=None) -> None:
        self.runner.reset(ids)

    def to_policy_command(self, command: np.ndarray) -> np.ndarray:
        """Protocol velocities -> the policy's u_t: discrete flags (sign) for LMO, velocities as-is otherwise."""
        if self.mode == "discrete":
            u = command.copy()
            u[:, :3] = np.sign(command[:, :3])
            return u
        return command

    def act(self, sim, command: np.ndarray, targets: np.ndarray):
        return self.runner.act(RobotState.from_sim(sim), self.to_policy_command(command), targets)


def resolve(spec: str) -> tuple[str, Path | None]:
    """'stand' -> ('stand', None); a shipped reference controller's name (x2-lmo, x2-velocity), a run or
    export directory or a policy.json -> ('exported', dir)."""
    from wbvla_cli import reference_controllers as shipped

    if spec in BUILTIN:
        return spec, None
    ref = shipped.path(spec)
    if ref is not None:
        return "exported", ref
    p = Path(spec)
    if p.is_file() and p.suffix == ".json":
        return "exported", p.parent
    if p.is_dir():
        if (p / "manifest.json").is_file():  # a run directory: it must be complete
            from wbvla_cli.runs import RunInfo

            RunInfo.load(p)
        if (p / "policy.json").is_file():
            return "exported", p
        raise ConfigError(
            f"--policy {p}: no policy.json in it (a complete train-lmo run or an export directory)"
        )
    from wbvla_cli.config import suggest

    if not p.exists() and "/" not in spec and not spec.endswith(".json"):
        names = BUILTIN + shipped.available()
        raise ConfigError(
            f"unknown policy '{spec}'{suggest(spec, names)}; built-in: {', '.join(names)}, or a path"
        )
    raise ConfigError(f"--policy {p}: not found")


def load(spec: str, robot, num_envs: int):
    kind, path = resolve(spec)
    if kind == "stand":
        return StandController(robot, num_envs)
    assert path is not None
    ctl = ExportedController(path, robot, num_envs)
    from wbvla_cli import reference_controllers as shipped

    if spec in shipped.SHIPPED:
        ctl.name = spec  # tables name a reference controller as the user did
    return ctl


def input_entry(spec: str) -> dict:
    """The manifest entry of a controller read as a parent: a complete run by its manifest hash, a shipped
    controller by name, an export directory by its sidecar's hash; built-ins by name."""
    from wbvla_cli import fsutil
    from wbvla_cli import reference_controllers as shipped
    from wbvla_cli.runs import MANIFEST, RunInfo

    kind, path = resolve(spec)
    if path is None:
        return {"controller": spec, "kind": "builtin"}
    entry = {"controller": spec, "sidecar_sha256": fsutil.sha256_file(path / "policy.json")}
    if spec in shipped.SHIPPED:
        return {**entry, "kind": "shipped"}
    if (path / MANIFEST).is_file():
        return {**RunInfo.load(path).as_input(), **entry}
    return {**entry, "path": str(path)}
