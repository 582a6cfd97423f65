"""The scripted operator's walk holds the other axes, as a person at the joystick would: a kept error that
leaves twice its tolerance is corrected first (one flag at a time), the walk resumes once it is back, and a
correction that never gets there is given up."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from wbvla_cli.tasks.teleop import Walk


class FakeWorld:
    def __init__(self):
        self.time, self.base_yaw, self.base_pos = 0.0, 0.0, np.zeros(3)


def _op(world):
    return SimpleNamespace(
        world=world, state=SimpleNamespace(command=np.zeros(4)), executor_speed=lambda: np.ones(3)
    )


def test_walk_corrects_a_kept_axis_first_then_resumes():
    w = FakeWorld()
    op = _op(w)
    walk = Walk("x", lambda w: 1.0, keep_heading=True, heading_tol=0.05, steer=False)
    walk.start(op)
    walk.step(op)
    assert op.state.command[:3].tolist() == [1.0, 0.0, 0.0]  # walking ahead
    w.base_yaw, w.time = 0.08, 0.1  # turned away, but within twice the tolerance: keep walking
    walk.step(op)
    assert op.state.command[:3].tolist() == [1.0, 0.0, 0.0]
    w.base_yaw, w.time = 0.12, 0.2  # past twice the tolerance: turn back (right), stop walking
    walk.step(op)
    assert op.state.command[:3].tolist() == [0.0, 0.0, -1.0]
    w.base_yaw, w.time = 0.07, 0.3  # still outside the tolerance: keep correcting (hysteresis)
    walk.step(op)
    assert op.state.command[:3].tolist() == [0.0, 0.0, -1.0]
    w.base_yaw, w.time = 0.03, 0.4  # back: the walk resumes
    walk.step(op)
    assert op.state.command[:3].tolist() == [1.0, 0.0, 0.0]


def test_walk_steers_while_it_walks_and_stops_to_turn_near_the_goal():
    """With steering (the default) a heading correction keeps the walk's flag on, both joystick axes at
    once; within 0.1 m of the goal (plus the coast) it turns on the spot."""
    w = FakeWorld()
    op = _op(w)
    remaining = {"e": 1.0}
    walk = Walk("x", lambda w: remaining["e"], keep_heading=True, heading_tol=0.05)
    walk.start(op)
    w.base_yaw, w.time = 0.12, 0.1
    walk.step(op)
    assert op.state.command[:3].tolist() == [1.0, 0.0, -1.0]  # walk on, turn back right
    remaining["e"], w.time = 0.12, 0.2  # nearly there: turn without walking
    walk.step(op)
    assert op.state.command[:3].tolist() == [0.0, 0.0, -1.0]


def test_stance_asks_for_more_when_the_pelvis_stops_short():
    """A controller that stops 6 cm above h*: after the settle time the command integrates the error, within
    the command's range; a pelvis at the height leaves the command where it was."""
    from wbvla_cli.tasks.executors import MAX_DROP
    from wbvla_cli.tasks.teleop import Stance

    w = FakeWorld()
    w.h_nom, w.base_pos = 0.74, np.array([0.0, 0.0, 0.70])
    op = _op(w)
    st = Stance(lambda w: 0.64, timeout=10.0)
    st.start(op)
    st.step(op)
    assert op.state.command[3] == 0.64  # as asked, before the settle time
    for t in np.arange(1.1, 4.0, 0.1):
        w.time = float(t)
        st.step(op)
    assert op.state.command[3] == pytest.approx(0.74 - MAX_DROP)  # asked for more, down to the range's end
    w.base_pos = np.array([0.0, 0.0, 0.64])
    before = op.state.command[3]
    assert st.step(op) and op.state.command[3] == before


def test_walk_holds_its_line_and_gives_up_a_correction_that_does_not_work():
    w = FakeWorld()
    op = _op(w)
    walk = Walk("x", lambda w: 1.0, keep_line=True, line_tol=0.04, max_correct_s=1.0)
    walk.start(op)
    w.base_pos = np.array([0.5, 0.1, 0.0])  # drifted 0.1 m left of the start line
    walk.step(op)
    assert op.state.command[:3].tolist() == [0.0, -1.0, 0.0]  # step right
    for t in np.arange(0.1, 1.3, 0.1):  # the drift does not go away
        w.time = float(t)
        walk.step(op)
    assert op.state.command[:3].tolist() == [1.0, 0.0, 0.0] and "y" not in walk.kept
