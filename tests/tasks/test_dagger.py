"""DAgger's mixed control (tasks/dagger.py) without a simulator: who drives, what is recorded."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from wbvla_cli.contracts import WholeBodyAction
from wbvla_cli.errors import ConfigError
from wbvla_cli.tasks.dagger import MixedControl


class _Const:
    """A policy that answers one fixed action and counts its calls."""

    def __init__(self, flag: float):
        self.action = WholeBodyAction(np.full(14, flag), np.zeros(2), np.array([flag, 0.0, 0.0, 0.7]))
        self.calls = 0

    def act(self, obs):
        self.calls += 1
        return self.action

    def reset(self, start):
        self.start = start

    def reset_privileged(self, world, executor):
        pass

    def walking(self):
        return False


def _mix(beta: float, block_s: float = 2.0, seed: int = 0):
    op, le = _Const(1.0), _Const(-1.0)
    m = MixedControl(op, le, beta, block_s, np.random.default_rng(seed), image_size=32)
    m.k, m.learner_drives, m.driver = 0, True, []  # reset_privileged without a world
    return m, op, le


def test_the_operator_is_recorded_and_the_driver_holds_for_a_block():
    m, op, le = _mix(0.5)
    obs = SimpleNamespace(robot="robot observation")
    for _ in range(400):
        recorded = m.act(obs)
        assert recorded.command[0] == 1.0  # always the operator's label
        assert m.executed is not None
        want = le.action if m.driver[-1] else op.action
        assert m.executed.command[0] == want.command[0]
    d = np.asarray(m.driver).reshape(-1, 20)  # 2 s blocks at 10 Hz
    assert (d == d[:, :1]).all()  # one driver per block
    assert 0.25 < d[:, 0].mean() < 0.75  # both drive, about half each
    assert (
        op.calls == le.calls == 400
    )  # the learner acts in the operator's blocks too (its ensemble stays whole)


@pytest.mark.parametrize("beta, share", [(0.0, 1.0), (1.0, 0.0)])
def test_the_operators_share_at_its_ends(beta, share):
    m, _, _ = _mix(beta)
    for _ in range(100):
        m.act(SimpleNamespace(robot=None))
    assert np.mean(m.driver) == share


def test_bad_settings_are_refused():
    with pytest.raises(ConfigError, match="share"):
        _mix(1.5)
    with pytest.raises(ConfigError, match="blocks"):
        _mix(0.5, block_s=0.0)


class _Counting(_Const):
    """A learner that sums the flags it executes, as a --command-state policy does, and is told otherwise."""

    def __init__(self, flag: float):
        super().__init__(flag)
        self.commanded = np.zeros(3)

    def act(self, obs):
        a = super().act(obs)
        self.commanded += a.command[:3]  # it counts its own action as executed
        return a

    def executed_instead(self, planned, executed):
        self.commanded += executed.command[:3] - planned.command[:3]


def test_a_learner_that_sums_its_executed_flags_counts_the_operators_in_the_operators_blocks():
    op, le = _Const(1.0), _Counting(-1.0)
    m = MixedControl(op, le, 0.5, 2.0, np.random.default_rng(0), image_size=32)
    m.k, m.learner_drives, m.driver = 0, True, []
    for _ in range(200):
        m.act(SimpleNamespace(robot=None))
    driven = np.asarray(m.driver)
    assert 0 < driven.sum() < len(driven)
    assert le.commanded[0] == -driven.sum() + (len(driven) - driven.sum())  # the flags actually executed
