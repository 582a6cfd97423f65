"""The typed seams: the robot's observation, the whole-body action on the wire, the three interfaces."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from wbvla_cli import contracts as C


def test_stacked_wire_rows_are_each_actions_wire_form():
    rng = np.random.default_rng(0)
    acts = [
        C.WholeBodyAction(rng.normal(size=C.ARM_DOF), rng.random(2), rng.normal(size=4)) for _ in range(5)
    ]
    rows = C.WholeBodyAction.stack_wire(acts, np.float32)
    assert rows.shape == (5, C.WIRE_DIM) and rows.dtype == np.float32
    np.testing.assert_array_equal(rows, np.array([a.to_wire() for a in acts], np.float32))
    assert C.WholeBodyAction.stack_wire([]).shape == (0, C.WIRE_DIM)
    short = C.WholeBodyAction(
        np.zeros(C.ARM_DOF - 1), np.zeros(3), np.zeros(4)
    )  # the right total, wrong fields
    with pytest.raises(ValueError, match="shapes"):
        C.WholeBodyAction.stack_wire([*acts, short])
    with pytest.raises(ValueError, match="shapes"):
        short.to_wire()


def test_action_round_trips_through_its_wire_form_and_refuses_bad_arrays():
    a = C.WholeBodyAction(
        np.linspace(-1, 1, C.ARM_DOF), np.array([0.0, 1.0]), np.array([1.0, 0.0, -1.0, 0.62])
    )
    wire = a.to_wire()
    assert wire.shape == (C.WIRE_DIM,) == (20,) and wire.dtype == np.float64
    b = C.WholeBodyAction.from_wire(wire.astype(np.float32))
    np.testing.assert_allclose(b.arm, a.arm, atol=1e-6)
    assert b.flags.tolist() == [1.0, 0.0, -1.0] and b.stance_height == pytest.approx(0.62)
    assert np.array_equal(C.WholeBodyAction.from_wire(wire).gripper, a.gripper)
    with pytest.raises(
        ValueError, match=r"shape \(19,\); expected \(20,\) = arm 14 \| gripper 2 \| command 4"
    ):
        C.WholeBodyAction.from_wire(wire[:19])
    bad = wire.copy()
    bad[15] = np.nan
    with pytest.raises(ValueError, match="not finite"):
        C.WholeBodyAction.from_wire(bad)
    t = C.WholeBodyAction.coerce((np.zeros(14), np.zeros(2), np.zeros(4)))
    assert t.arm.shape == (14,)
    with pytest.raises(TypeError):
        C.WholeBodyAction.coerce("forward")


def test_a_learned_policy_sees_no_simulator(tmp_path):
    obs = C.RobotObservation(0.1, None, C.Proprioception(np.zeros(3), np.zeros(3), np.array([1.0, 0, 0, 0]), 0.6),
                             "pick up the bag")  # fmt: skip
    assert not hasattr(obs, "world") and obs.stance_height == 0.6
    fields = {f for f in C.RobotObservation.__dataclass_fields__}
    assert fields == {"time", "head_rgb", "proprio", "instruction"}


def test_implementations_satisfy_their_protocols():
    from wbvla_cli import tasks
    from wbvla_cli.lmo.controllers import StandController
    from wbvla_cli.robots import registry
    from wbvla_cli.tasks.executors import KinematicExecutor
    from wbvla_cli.tasks.teleop import ScriptedTeleop

    robot = registry.get("x2")
    assert isinstance(StandController(robot, 2), C.LocomotionController)
    assert isinstance(KinematicExecutor(), C.Executor)
    teleop = ScriptedTeleop(tasks.get("bag-packing"))
    assert isinstance(teleop, C.PrivilegedTaskPolicy) and not isinstance(teleop, C.TaskPolicy)


def test_a_python_policy_that_claims_privilege_is_refused(tmp_path, monkeypatch):
    from wbvla_cli import tasks
    from wbvla_cli.errors import ConfigError
    from wbvla_cli.robots import registry
    from wbvla_cli.tasks import policies

    (tmp_path / "sneaky.py").write_text(
        "class P:\n    privileged = True\n    needs_image = False\n"
        "    def reset(self, s): pass\n    def act(self, o): pass\n"
        "def make(task, robot): return P()\n"
    )
    monkeypatch.syspath_prepend(str(tmp_path))
    with pytest.raises(ConfigError, match="only the scripted teleoperator"):
        policies.make("python:sneaky:make", tasks.get("bag-packing"), registry.get("x2"))


@pytest.mark.parametrize(
    ("module", "forbidden"),
    [
        ("wbvla_cli.data.collect", "wbvla_cli.tasks"),  # the task suite registers its generator into data
        ("wbvla_cli.tasks.evaluate", "wbvla_cli.evaluation"),  # both read controllers from lmo
        ("wbvla_cli.lmo.controllers", "wbvla_cli.evaluation"),
    ],
)
def test_package_boundaries(module, forbidden):
    code = (
        f"import sys, {module}; bad = sorted(m for m in sys.modules if m.startswith('{forbidden}'));"
        " print(','.join(bad)); sys.exit(1 if bad else 0)"
    )
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, f"{module} imports {p.stdout.strip()} {p.stderr[-500:]}"
