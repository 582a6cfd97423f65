"""AgiBot World import on a small fixture written in its layout."""

from __future__ import annotations

import json

import h5py
import numpy as np
import pytest

from tests.conftest import assert_one_line_error
from tests.data.helpers import write_h264
from wbvla_cli.data.store import ClipStore


def _episode(root, task, eid, n, segments, joints_key="state/joint/position", proprio="proprio_stats.h5"):
    rng = np.random.default_rng(int(eid))
    frames = rng.integers(0, 255, (n, 96, 128, 3), dtype=np.uint8)
    frames[:] = frames[:1]  # a static head view
    vdir = root / "observations" / task / eid / "videos"
    vdir.mkdir(parents=True)
    write_h264(vdir / "head_color.mp4", frames, 30.0)
    pdir = root / "proprio_stats" / task / eid
    pdir.mkdir(parents=True)
    q = np.cumsum(rng.normal(0, 0.01, (n, 14)), axis=0).astype(np.float32)
    with h5py.File(pdir / proprio, "w") as f:
        f[joints_key] = q
        f["state/effector/position"] = np.zeros((n, 2), np.float32)
    return {
        "episode_id": int(eid),
        "task_name": "Pack the groceries",
        "init_scene_text": "a table with a bag and fruit",
        "label_info": {
            "action_config": [
                {"start_frame": a, "end_frame": b, "action_text": t, "skill": "Pick"} for a, b, t in segments
            ]
        },
    }, q


@pytest.fixture
def agibot_root(tmp_path):
    root = tmp_path / "agibot"
    (root / "task_info").mkdir(parents=True)
    e1, q1 = _episode(
        root, "327", "648642", 40, [(0, 19, "Grasp the apple"), (20, 39, "Place the apple in the bag")]
    )
    e2, q2 = _episode(root, "327", "648649", 30, [], proprio="aligned_joints.h5")
    (root / "task_info" / "task_327.json").write_text(json.dumps([e1, e2]))
    return root, {"648642": q1, "648649": q2}


def test_import_keeps_instructions_and_arm_joints(cli, agibot_root, tmp_path):
    root, joints = agibot_root
    proc = cli(
        "collect-ego",
        "--agibot",
        str(root),
        "--fps",
        "0",
        "--size",
        "64",
        "--runs-root",
        str(tmp_path / "r"),
        "--json",
    )
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout)
    assert out["clips"] == 3 and out["frames"] == 70 and out["failed"] == []
    with ClipStore(out["store"]) as s:
        texts = [c.instruction for c in s.clips]
        assert texts == ["Grasp the apple", "Place the apple in the bag", "Pack the groceries"]
        assert all(c.domain == "mani" and c.primitive == "manipulate" and c.has_arm_joints for c in s.clips)
        assert [c.length for c in s.clips] == [20, 20, 30]
        np.testing.assert_allclose(s.per_frame(1, "arm_joints"), joints["648642"][20:40])
        np.testing.assert_allclose(s.per_frame(2, "arm_joints"), joints["648649"])
    man = json.loads(next((tmp_path / "r" / "collect-ego").glob("*/manifest.json")).read_text())
    assert man["kind"] == "mani"


def test_bad_episodes_are_named_and_others_imported(cli, agibot_root, tmp_path):
    root, _ = agibot_root
    info = json.loads((root / "task_info" / "task_327.json").read_text())
    e3, _ = _episode(root, "327", "700001", 20, [], joints_key="state/wrong/key")
    info.append(e3)
    info.append({"episode_id": 700002, "task_name": "missing files"})
    (root / "task_info" / "task_327.json").write_text(json.dumps(info))
    proc = cli("collect-ego", "--agibot", str(root), "--runs-root", str(tmp_path / "r"), "--json")
    assert proc.returncode == 3
    out = json.loads(proc.stdout)
    assert out["clips"] == 3 and len(out["failed"]) == 2
    assert "state/joint/position" in proc.stderr and "700002" in proc.stderr


def test_not_an_agibot_root(cli, tmp_path):
    (tmp_path / "x").mkdir()
    assert_one_line_error(
        cli("collect-ego", "--agibot", str(tmp_path / "x"), "--runs-root", str(tmp_path / "r")), "task_info"
    )
    assert not (tmp_path / "r").exists()
