"""The scripted operator's walk holds the other axes, as a person at the joystick would: a kept error that
leaves twice its tolerance is corrected first (one flag at a time), the walk resumes once it is back, and a
correction that never gets there is given up."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from wbvla_cli.tasks.teleop import RunOn, Walk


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


def test_run_on_lets_go_early_and_never_asks_for_the_way_back():
    """pick-place's sideways walk to the basket: the error less the robot's run-on (lateral speed x seconds),
    and with a direction nothing but zero once coasting will get there or the goal is already passed."""
    w = FakeWorld()
    err = {"e": -0.5}  # the goal 0.5 m to the right
    walk_right = RunOn(lambda w: err["e"], seconds=0.6, direction=-1.0)
    assert walk_right(w) == pytest.approx(-0.5)  # standing still: the whole error
    for t in (0.1, 0.2, 0.3, 0.4):  # moving right at 0.4 m/s
        w.time, w.base_pos = t, np.array([0.0, -0.4 * t, 0.0])
        err["e"] = -0.5 + 0.4 * t
        e = walk_right(w)
    assert e == pytest.approx(-0.34 + 0.24)  # 0.34 m left, 0.24 m of it coasting
    w.time, w.base_pos, err["e"] = 0.5, np.array([0.0, -0.2, 0.0]), -0.2
    assert walk_right(w) == 0.0  # coasting covers the rest: let go
    err["e"] = 0.15  # past the goal: a one-way walk does not ask to go back
    assert walk_right(w) == 0.0
    both_ways = RunOn(lambda w: 0.15, seconds=0.6)
    assert both_ways(FakeWorld()) == pytest.approx(0.15)


def test_walk_together_counters_every_kept_axis_beside_its_own_flag():
    """pick-place's walk to the basket with both sticks: each kept axis out of its band gets its own flag at
    once, the walk's flag stays on, and the walk does not end while a correction is on."""
    w = FakeWorld()
    op = _op(w)
    remaining = {"y": -0.5, "x": 0.0}
    walk = Walk(
        "y",
        lambda w: remaining["y"],
        keep={"yaw": (lambda w: -w.base_yaw, 0.1), "x": (lambda w: remaining["x"], 0.04)},
        together=True,
        settle=0.0,
    )
    walk.start(op)
    walk.step(op)
    assert op.state.command[:3].tolist() == [0.0, -1.0, 0.0]  # sideways right, nothing to correct
    w.base_yaw, remaining["x"], w.time = 0.25, -0.1, 0.1  # turned left and too close: back off, turn right
    walk.step(op)
    assert op.state.command[:3].tolist() == [-1.0, -1.0, -1.0]
    w.base_yaw, remaining["x"], remaining["y"], w.time = 0.15, -0.03, 0.0, 0.2  # x back in band; yaw not yet
    assert not walk.step(op)  # there on y, but still turning: not over
    assert op.state.command[:3].tolist() == [0.0, 0.0, -1.0]
    w.base_yaw, w.time = 0.05, 0.3
    assert walk.step(op) and op.state.command[:3].tolist() == [0.0, 0.0, 0.0]


class FakeIK:
    def __init__(self):
        self.goals: list[dict] = []

    def step(self, goals):
        self.goals.append(goals)


def test_reach_ends_at_its_until_before_the_hand_is_at_its_goal():
    """pick-place closes the hand once it is at the handle instead of pushing on to the goal."""
    from wbvla_cli.tasks.teleop import Reach

    w = FakeWorld()
    w.hand = np.zeros(3)
    w.hand_pos = lambda h: w.hand
    op = _op(w)
    op.ik = FakeIK()
    near = {"v": False}
    reach = Reach({"right": lambda w: np.array([0.3, 0.0, 0.0])}, until=lambda w: near["v"])
    reach.start(op)
    for t in (0.0, 0.1, 0.2):
        w.time = t
        assert not reach.step(op)
    near["v"] = True
    assert reach.step(op)  # over, far from the goal and before its 1.2 s line
    assert len(op.ik.goals) == 4 and op.ik.goals[-1]["right"][0] < 0.3


def test_reach_ends_when_the_hands_stop_coming_closer_not_at_its_time_out():
    """A hand that stops 3 cm short after its line (a robot squatting short of h*): the reach is over once it
    has come no closer for stall_s, long before the 6 s time-out; a hand still closing in keeps it going,
    and stall_s 0 waits for the time-out."""
    from wbvla_cli.tasks.teleop import STALL_S, Reach

    def run(stall_s, closing):
        w = FakeWorld()
        w.hand_pos = lambda h: np.array(
            [0.27 + (0.01 * min(w.time, 4.0) / 4.0 if closing else 0.0), 0.0, 0.0]
        )
        op = _op(w)
        op.ik = FakeIK()
        reach = Reach({"right": lambda w: np.array([0.3, 0.0, 0.0])}, stall_s=stall_s)
        reach.start(op)  # 3 cm to go at 0.25 m/s: the shortest line, 0.2 s
        for k in range(100):
            w.time = 0.1 * k
            if reach.step(op):
                return w.time
        return None

    ended = run(STALL_S, closing=False)
    assert ended is not None and STALL_S < ended <= 0.2 + STALL_S + 0.05
    assert run(STALL_S, closing=True) > 4.0  # 2.5 mm a second: still coming closer until it stops at 4 s
    assert run(0.0, closing=False) == pytest.approx(6.1)  # waits out the time-out
