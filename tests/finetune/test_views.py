"""Scene views (finetune/views.py): labelled head images of fresh layouts from poses off the demonstrations'
paths, for the scene head alone."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from tests.conftest import assert_one_line_error, finetune_run, run_cli_here


def test_place_puts_the_object_where_the_scene_pose_says(demo_store):
    """The robot is placed so the object lies at the requested (x, y) in the pelvis heading frame, the pelvis
    at the requested yaw and height and the arms at the requested joints: the label a view carries is the
    pose it was rendered from."""
    from wbvla_cli import tasks
    from wbvla_cli.finetune.views import place
    from wbvla_cli.robots import registry
    from wbvla_cli.tasks.executors import KinematicExecutor
    from wbvla_cli.tasks.world import TaskWorld

    robot, task = registry.get("x2"), tasks.get("cart-pushing")
    world = TaskWorld(robot, task.layout(np.random.default_rng([300, 0]), "default", 0))
    ex = KinematicExecutor()
    ex.reset(world)
    target = next(iter(world.layout.grasp_points))
    arm = world.q_lower[world.arms] + 0.3 * (world.q_upper[world.arms] - world.q_lower[world.arms])
    try:
        for pose, h in (((0.6, -0.2, 0.4), world.h_nom - 0.05), ((1.2, 0.3, -1.1), world.h_nom)):
            place(world, ex, np.array(pose), target, arm, h)
            rel = world.to_base(world.body_pos(target))
            assert rel[:2] == pytest.approx(pose[:2], abs=1e-6)
            assert math.remainder(world.base_yaw - pose[2], math.tau) == pytest.approx(0.0, abs=1e-6)
            assert world.base_pos[2] == pytest.approx(h, abs=1e-6)
            assert world.joint_pos[world.arms] == pytest.approx(arm, abs=1e-9)
    finally:
        world.close()


def test_views_come_from_pregrasp_frames_perturbed_in_fresh_layouts(demo_store):
    """Views: per task the number asked, the demonstrations' image size, labels spread around the
    demonstrations' pre-grasp poses, the same for one seed and other images for another."""
    from wbvla_cli.finetune.data import load
    from wbvla_cli.finetune.views import _pregrasp, render_views

    demos = load([str(demo_store)], scene=True)
    calls: list[int] = []
    v = render_views(demos, 10, 300, advance=calls.append)
    assert len(v) == 10 and len(calls) == 10 and set(v.task) == {"cart-pushing"}
    assert v.images.shape == (10, demos.image_size, demos.image_size, 3) and v.images.dtype == np.uint8
    assert v.images.reshape(10, -1).std(1).min() > 0  # something is in view, not a blank frame
    assert all("cart" in s for s in v.instruction)
    pre = _pregrasp(demos, demos.train_clips())
    assert pre and all(demos.grip[c][: t + 1].max() < 0.5 for c, t in pre)  # before any closing
    recorded = np.stack([demos.scene[c][t] for c, t in pre])
    assert np.abs(v.scene[:, :2] - recorded[:, :2].mean(0)).mean() < 1.0  # near the demonstrations' poses
    assert v.scene[:, :2].std(0).min() > 0.03  # and spread off their paths
    again = render_views(demos, 10, 300)
    assert np.array_equal(again.images, v.images) and np.array_equal(again.scene, v.scene)
    other = render_views(demos, 10, 301)
    assert not np.array_equal(other.images, v.images)


def test_finetune_trains_the_scene_head_on_views_and_scores_it_on_held_out_ones(demo_store, tmp_path):
    """--scene-views N: the views join each batch for the scene loss (logged apart as view_l1), the held-out
    views (seed + 1) score the head in val; without --scene-weight, or negative, refused in one line."""
    run = finetune_run(tmp_path, "--vla", "none", "--data", str(demo_store), "--width", "32", "--depth", "1",
                       "--heads", "2", "--scene-weight", "1", "--scene-input", "--scene-views", "6")  # fmt: skip
    assert run["val"]["view_xy_l1_m"] > 0 and run["val"]["view_yaw_l1_rad"] > 0
    rows = [json.loads(x) for x in (Path(run["run_dir"]) / "metrics.jsonl").read_text().splitlines()]
    logged = [r["loss_view_l1"] for r in rows if "loss_view_l1" in r]
    assert logged and all(np.isfinite(logged))
    cfg = json.loads((Path(run["run_dir"]) / "config.json").read_text())
    assert cfg["scene_views"] == 6 and cfg["views_seed"] == 300
    root = tmp_path / "bad"
    base = ["finetune", "--runs-root", str(root), "--steps", "2", "--vla", "none", "--data", str(demo_store)]
    assert_one_line_error(run_cli_here(*base, "--scene-views", "4"), "--scene-weight")
    assert_one_line_error(run_cli_here(*base, "--scene-weight", "1", "--scene-views", "-1"), "--scene-views")
    assert not root.exists()
