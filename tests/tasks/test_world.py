"""The grasp weld rule, the kinematic executor and the episode protocol."""

from __future__ import annotations

import math

import numpy as np
import pytest

from wbvla_cli import tasks
from wbvla_cli.contracts import WholeBodyAction
from wbvla_cli.errors import ConfigError
from wbvla_cli.lmo.commands import ReferenceShaper, ShapingConfig
from wbvla_cli.robots import registry
from wbvla_cli.sim.scene import Prop
from wbvla_cli.tasks import executors
from wbvla_cli.tasks.base import Task
from wbvla_cli.tasks.episode import check_action, run_episode
from wbvla_cli.tasks.world import Layout, TaskWorld


@pytest.fixture(scope="module")
def robot():
    return registry.get("x2")


def _box_world(robot, at_hand: bool) -> TaskWorld:
    """A 1 kg box on a table; its left grasp point at the left hand's site (or 20 cm away)."""
    w0 = TaskWorld(robot, Layout([], (0, 0, 0), {}, "", 5.0))
    hand = w0.hand_pos("left")
    w0.close()
    x = hand[0] + 0.12 + (0.0 if at_hand else 0.2)
    top = hand[2] - 0.08
    props = [
        Prop("table", (x + 0.05, hand[1]), size=(0.12, 0.12, top / 2)),
        Prop("box", (x, hand[1]), size=(0.08, 0.08, 0.08), mass=1.0, name="obj", z=top),
    ]
    return TaskWorld(robot, Layout(props, (0, 0, 0), {"obj": {"left": (-0.12, 0.0, 0.0)}}, "", 5.0))


def _hold_still(w: TaskWorld, closure: float, steps: int, ex) -> None:
    w.set_upper_body(w.targets[w.arms].copy(), np.array([closure, 0.0]))
    for _ in range(steps):
        ex.step(np.array([0.0, 0.0, 0.0, w.h_nom]))
        w.update_grasps()


def test_a_closed_gripper_at_a_grasp_point_welds_without_moving_the_object(robot):
    w = _box_world(robot, at_hand=True)
    ex = executors.make("kinematic", robot)
    ex.reset(w)
    _hold_still(w, 0.0, 5, ex)
    assert w.held_by("obj") == set()
    rel0 = w.body_pos("obj") - w.hand_pos("left")
    _hold_still(w, 1.0, 1, ex)
    assert w.held_by("obj") == {"left"}
    _hold_still(w, 1.0, 50, ex)
    assert np.linalg.norm(w.body_pos("obj") - w.hand_pos("left") - rel0) < 0.01  # carried rigidly
    _hold_still(w, 0.0, 1, ex)
    assert w.held_by("obj") == set()  # opening releases
    w.close()


def test_a_closed_gripper_away_from_the_grasp_point_holds_nothing(robot):
    w = _box_world(robot, at_hand=False)
    ex = executors.make("kinematic", robot)
    ex.reset(w)
    _hold_still(w, 1.0, 20, ex)
    assert w.held_by("obj") == set()
    w.close()


def test_kinematic_executor_follows_the_shaped_command(robot):
    w = TaskWorld(robot, Layout([], (0.0, 0.0, 0.3), {}, "", 10.0))
    ex = executors.make("kinematic", robot)
    ex.reset(w)
    for _ in range(150):  # 3 s forward at the 0.3 m/s cruise speed
        ex.step(np.array([1.0, 0.0, 0.0, w.h_nom]))
    for _ in range(50):
        ex.step(np.array([0.0, 0.0, 0.0, w.h_nom - 0.1]))
    p = w.base_pos
    d = math.hypot(p[0], p[1])
    # the distance the LMO interface's shaped reference covers: ramp-up, cruise, and the decay after release
    shaper = ReferenceShaper(1, ShapingConfig(), 0.02)
    shaper.reset(np.array([0]), np.array([w.h_nom]))
    flags = [1.0] * 150 + [0.0] * 50
    expected = sum(
        0.02
        * shaper.step(np.array([[f, 0.0, 0.0]]), np.array([[0.3, 0.3, 0.3]]), np.array([w.h_nom]))[0][0, 0]
        for f in flags
    )
    assert 0.85 < expected < 1.0
    assert d == pytest.approx(expected, abs=0.005)
    assert abs(math.atan2(p[1], p[0]) - 0.3) < 1e-6  # along the heading
    assert abs(p[2] - (w.h_nom - 0.1)) < 0.005  # the stance height, reached through the legs
    assert not w.fallen()
    w.close()


def test_executor_specs_are_checked(robot):
    with pytest.raises(ConfigError, match="unknown executor"):
        executors.make("kinematc", robot)
    with pytest.raises(ConfigError, match="not found"):
        executors.make("lmo:/nonexistent/run", robot)


class _Predicates(Task):
    """A task whose subgoal predicates are switched on at given times (to test the protocol)."""

    name = "probe"
    subgoals = ("first", "second")
    variants = {"default": ""}

    def __init__(self, t1: float | None, t2: float | None):
        self.t1, self.t2 = t1, t2

    def layout(self, rng, variant, episode):
        return Layout([], (0, 0, 0), {}, "stand still", 3.0)

    def check(self, world):
        t = world.time
        return (self.t1 is not None and t >= self.t1, self.t2 is not None and t >= self.t2)


class _Hold:
    needs_image = False

    def __init__(self, bad=None):
        self.bad = bad

    def reset(self, start):
        self.start = start

    def act(self, obs):
        assert not hasattr(obs, "world")  # a learned policy sees what a robot has, not the simulator
        arm = self.start.arm_default.copy()
        if self.bad == "nan" and obs.time > 1.0:
            arm[0] = float("nan")
        if self.bad == "range":
            arm[3] = 9.0
        return WholeBodyAction(arm, np.zeros(2), np.array([0.0, 0.0, 0.0, self.start.stance_height]))


def _run(robot, task, policy):
    w = TaskWorld(robot, task.layout(None, "default", 0))
    r = run_episode(task, w, policy, executors.make("kinematic", robot), variant="default", seed=0, episode=0)
    w.close()
    return r


def test_subgoals_are_judged_in_order_with_durations(robot):
    r = _run(robot, _Predicates(1.0, 2.0), _Hold())
    assert r.success and r.reason == ""
    assert r.subgoals["first"]["duration_s"] == pytest.approx(1.0, abs=0.03)
    assert r.subgoals["second"]["duration_s"] == pytest.approx(1.0, abs=0.03)
    # the second predicate holding early does not count before the first subgoal is confirmed (0.3 s hold)
    r = _run(robot, _Predicates(2.0, 0.0), _Hold())
    assert r.success and r.subgoals["first"]["duration_s"] == pytest.approx(2.0, abs=0.03)
    assert r.subgoals["second"]["duration_s"] == pytest.approx(0.3, abs=0.03)
    r = _run(robot, _Predicates(None, 0.0), _Hold())
    assert not r.success and not r.subgoals["second"]["success"]
    assert "time limit" in r.reason and "first" in r.reason


def test_nan_and_out_of_range_actions_fail_the_episode_with_a_reason(robot):
    r = _run(robot, _Predicates(None, None), _Hold("nan"))
    assert not r.success and "non-finite" in r.reason and 1.0 < r.sim_seconds < 1.5
    r = _run(robot, _Predicates(None, None), _Hold("range"))
    assert "out of range" in r.reason and robot.arms[3] in r.reason
    w = TaskWorld(robot, Layout([], (0, 0, 0), {}, "", 1.0))
    arm = w.default[w.arms]
    assert "flags" in check_action(w, arm, np.zeros(2), np.array([2.0, 0, 0, w.h_nom]), 0.15)
    assert "stance height" in check_action(w, arm, np.zeros(2), np.array([0, 0, 0, w.h_nom - 0.5]), 0.15)
    assert "gripper" in check_action(w, arm, np.array([1.5, 0]), np.array([0, 0, 0, w.h_nom]), 0.15)
    assert check_action(w, arm, np.zeros(2), np.array([0, 0, 0, w.h_nom]), 0.15) == ""
    w.close()


def test_unknown_task_and_variant_name_the_choices():
    with pytest.raises(ConfigError, match="unknown task 'bag-pakcing'.*bag-packing"):
        tasks.get("bag-pakcing")
    with pytest.raises(ConfigError, match="no variant 'height-30'.*height-25"):
        tasks.check_variant(tasks.get("pick-place"), "height-30")


def test_a_robot_without_grippers_or_grasp_sites_is_refused(robot):
    import dataclasses

    from wbvla_cli.tasks.world import check_robot

    check_robot(robot)
    with pytest.raises(ConfigError, match="needs two 7-joint arms with grippers"):
        check_robot(dataclasses.replace(robot, grippers=()))
