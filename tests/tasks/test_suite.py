"""The four tasks: layouts follow their variants, and the scripted teleoperator solves every subgoal."""

from __future__ import annotations

import math

import numpy as np
import pytest

from wbvla_cli import tasks
from wbvla_cli.robots import registry
from wbvla_cli.tasks import executors
from wbvla_cli.tasks.episode import run_episode
from wbvla_cli.tasks.pick_place import SEEN_HEIGHTS, UNSEEN_HEIGHTS
from wbvla_cli.tasks.teleop import ScriptedTeleop
from wbvla_cli.tasks.world import TaskWorld


def _episodes(name: str, variant: str, n: int, seed: int = 0):
    robot = registry.get("x2")
    task = tasks.get(name)
    out = []
    for k in range(n):
        w = TaskWorld(robot, task.layout(np.random.default_rng([seed, k]), variant, k))
        out.append(run_episode(task, w, ScriptedTeleop(task), executors.make("kinematic", robot), variant=variant,
                               seed=seed, episode=k))  # fmt: skip
        w.close()
    return task, out


@pytest.mark.slow
@pytest.mark.parametrize("name", ["bag-packing", "box-loading", "cart-pushing", "pick-place"])
def test_scripted_teleop_succeeds_on_nine_of_ten_per_subgoal(name):
    task, results = _episodes(name, "default", 10, seed=7)
    for sg in task.subgoals:
        ok = sum(r.subgoals[sg]["success"] for r in results)
        assert ok >= 9, (sg, [r.reason for r in results if not r.success])


@pytest.mark.parametrize(
    ("name", "variant"),
    [("bag-packing", "other-bag"), ("box-loading", "containers"), ("cart-pushing", "load-60kg")],
)
def test_appendix_c6_variants_change_the_object_and_stay_solvable(name, variant):
    task = tasks.get(name)
    a = task.layout(np.random.default_rng([3, 0]), "default", 0)
    b = task.layout(np.random.default_rng([3, 0]), variant, 0)
    obj = {"bag-packing": "bag", "box-loading": "box", "cart-pushing": "cart"}[name]
    pa = next(p for p in a.props if p.name == obj)
    pb = next(p for p in b.props if p.name == obj)
    assert pb.mass > pa.mass
    _, results = _episodes(name, variant, 2, seed=3)
    assert all(r.success for r in results), [r.reason for r in results]


def test_pick_place_start_pose_and_height_variants():
    task = tasks.get("pick-place")
    rng = np.random.default_rng(0)
    for d in (1.0, 1.25, 1.5):
        lay = task.layout(rng, f"dist-{d}", 0)
        assert lay.start[0] == pytest.approx(-d) and lay.start[2] == 0.0
    for side, sign in (("left", 1), ("right", -1)):
        for cm in (25, 50, 75):
            lay = task.layout(rng, f"lateral-{side}-{cm}", 0)
            bag = next(p for p in lay.props if p.name == "bag")
            assert lay.start[1] - (bag.pos[1] + 0.29) == pytest.approx(sign * cm / 100)
        for deg in (30, 45, 60):
            assert task.layout(rng, f"heading-{side}-{deg}", 0).start[2] == pytest.approx(
                sign * math.radians(deg)
            )
    for cm in SEEN_HEIGHTS + UNSEEN_HEIGHTS:
        lay = task.layout(rng, f"height-{cm}", 0)
        assert lay.info["table_top"] == pytest.approx(cm / 100)
    # the table keeps its training colour on even episodes of an evaluation variant, and changes on odd ones
    t0 = next(p for p in task.layout(rng, "dist-1.0", 0).props if p.name == "table").rgba
    t1 = next(p for p in task.layout(rng, "dist-1.0", 1).props if p.name == "table").rgba
    assert t0 != t1


@pytest.mark.parametrize("variant", ["dist-1.5", "heading-right-60", "height-20"])
def test_generalisation_variants_are_solvable_by_the_teleoperator(variant):
    _, results = _episodes("pick-place", variant, 2, seed=5)
    assert all(r.success for r in results), [r.reason for r in results]


def test_a_timed_out_subgoal_says_whether_the_hands_got_there():
    """A robot that stands still times out 'never reached'; the operator's script stopped just before it closes
    the grippers at the handle times out 'missed grasp'; both grouped by kind for failures.md."""
    import dataclasses

    from wbvla_cli.contracts import WholeBodyAction
    from wbvla_cli.tasks.evaluate import failure_kind

    robot = registry.get("x2")
    task = tasks.get("cart-pushing")

    class Still:  # arms at the default pose, no locomotion, grippers open
        needs_image, privileged = False, False

        def reset(self, start):
            self.start = start

        def act(self, obs):
            return WholeBodyAction(
                self.start.arm_default, np.zeros(2), np.array([0, 0, 0, self.start.stance_height])
            )

    class NoClose(ScriptedTeleop):  # the privileged operator, its gripper commands dropped
        def act(self, obs):
            a = WholeBodyAction.coerce(super().act(obs))
            return WholeBodyAction(a.arm, np.zeros(2), a.command)

    def run(policy, seconds):
        layout = dataclasses.replace(
            task.layout(np.random.default_rng([0, 0]), "default", 0), max_seconds=seconds
        )
        w = TaskWorld(robot, layout)
        try:
            return run_episode(task, w, policy, executors.make("kinematic", robot), variant="default", seed=0,
                               episode=0)  # fmt: skip
        finally:
            w.close()

    still = run(Still(), 1.0)
    assert failure_kind(still.reason) == "timed out before grab-handle (never reached)", still.reason
    missed = run(NoClose(task), 20.0)
    assert failure_kind(missed.reason) == "timed out before grab-handle (missed grasp)", missed.reason
