"""`eval-sim --metric tasks` and `collect-ego --synthetic teleop` through the real CLI."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import h5py
import numpy as np
import pytest

from tests.conftest import assert_one_line_error, run_cli, run_cli_here
from wbvla_cli.data.store import ClipStore
from wbvla_cli.robots import registry


def _json(p: subprocess.CompletedProcess) -> dict:
    assert p.returncode == 0, p.stderr[-3000:]
    return json.loads(p.stdout)


@pytest.fixture
def lmo_run(tiny_lmo_run):
    return tiny_lmo_run


@pytest.mark.slow
def test_eval_tasks_writes_the_table_episodes_and_watchable_videos(tmp_path):
    out = _json(run_cli("eval-sim", "--metric", "tasks", "--task", "cart-pushing", "--episodes", "2", "--json",
                        "--runs-root", str(tmp_path)))  # fmt: skip
    cells = out["tasks"]["cart-pushing"]
    assert set(cells) == {"grab-handle", "push-ahead"}
    for c in cells.values():
        assert c["episodes"] == 2 and c["success"] == 2 and c["mean_duration_s"] > 0
    assert out["avg_score"] == 1.0
    run = Path(out["run_dir"])
    assert "| scripted | 2/2 | 2/2 | 100.0% |" in (run / "table.md").read_text()
    lines = [json.loads(x) for x in (run / "episodes.jsonl").read_text().splitlines()]
    assert [r["episode"] for r in lines] == [0, 1] and all(r["success"] for r in lines)
    assert (run / "tasks.png").stat().st_size > 1000 and (run / "durations.md").is_file()
    assert (run / "keyframes.png").stat().st_size > 10000
    import imageio_ffmpeg

    videos = sorted((run / "videos" / "scripted").glob("*.mp4"))
    assert [v.name for v in videos] == ["cart-pushing-000.mp4"]  # --videos defaults to one episode per task
    reader = imageio_ffmpeg.read_frames(str(videos[0]))
    meta = next(reader)
    frames = [np.frombuffer(f, np.uint8) for f in reader]
    assert meta["size"] == (560, 240) and len(frames) == lines[0]["steps"] + 1
    assert np.std(frames[len(frames) // 2]) > 10  # an image, not a blank


@pytest.mark.slow
def test_a_policy_that_outputs_nan_fails_its_episodes_and_the_evaluation_goes_on(tmp_path):
    (tmp_path / "nanpolicy.py").write_text(
        "import numpy as np\n"
        "class P:\n"
        "    needs_image = True\n"
        "    def reset(self, start): self.n = len(start.arm_joints); self.h = start.stance_height\n"
        "    def act(self, obs):\n"
        "        assert obs.image is not None and obs.image.shape == (32, 32, 3)\n"
        "        return np.full(self.n, np.nan), np.zeros(2), np.array([0., 0., 0., self.h])\n"
        "def make(task, robot): return P()\n"
    )
    env = {**os.environ, "PYTHONPATH": f"{tmp_path}{os.pathsep}{os.environ.get('PYTHONPATH', '')}"}
    p = subprocess.run([sys.executable, "-m", "wbvla_cli", "eval-sim", "--metric", "tasks", "--task", "all",
                        "--episodes", "1", "--videos", "0", "--policy", "python:nanpolicy:make", "--policy", "scripted",
                        "--json", "--runs-root", str(tmp_path / "runs"), "--config", str(_size_config(tmp_path))],
                       capture_output=True, text=True, env=env, timeout=600)  # fmt: skip
    out = _json(p)
    assert out["avg_score"] == 0.0 and out["policies"]["scripted"]["avg_score"] == 1.0
    lines = [json.loads(x) for x in (Path(out["run_dir"]) / "episodes.jsonl").read_text().splitlines()]
    bad = [r for r in lines if r["policy"] == "nanpolicy:make"]
    assert len(bad) == 4 and all("non-finite" in r["reason"] for r in bad)
    # the failures are tabulated per task by kind, and the successes are not
    fails = out["policies"]["nanpolicy:make"]["failures"]
    assert fails == {t: {"non-finite action": 1} for t in fails} and len(fails) == 4
    assert all(not v for v in out["policies"]["scripted"]["failures"].values())
    assert "non-finite action" in (Path(out["run_dir"]) / "failures.md").read_text()


def _size_config(tmp_path: Path) -> Path:
    cfg = tmp_path / "small.json"
    cfg.write_text(json.dumps({"tasks": {"size": 32}}))
    return cfg


def test_lmo_executor_runs_a_trained_controller_on_the_full_physics(tmp_path, lmo_run):
    out = _json(run_cli("eval-sim", "--metric", "tasks", "--task", "cart-pushing", "--episodes", "1", "--videos",
                        "0", "--executor", f"lmo:{lmo_run}", "--json", "--runs-root", str(tmp_path)))  # fmt: skip
    line = json.loads((Path(out["run_dir"]) / "episodes.jsonl").read_text().splitlines()[0])
    assert line["executor"] == "lmo:lmo"
    # a one-iteration controller cannot balance: the episode ends on the fall, with the reason recorded
    assert not line["success"] and line["reason"] == "the robot fell"


@pytest.mark.slow
def test_teleop_demonstrations_store(tmp_path):
    out = _json(run_cli("collect-ego", "--synthetic", "teleop", "--task", "cart-pushing", "--episodes", "2",
                        "--size", "48", "--workers", "1", "--json", "--runs-root", str(tmp_path)))  # fmt: skip
    assert out["clips"] == 2 and out["episodes"] == {
        "total": 2,
        "success": 2,
        "subgoals": {"grab-handle": 2, "push-ahead": 2},
    }
    with ClipStore(out["store"]) as store:
        assert {c.domain for c in store.clips} == {"task"}
        assert all("cart" in c.instruction for c in store.clips)
        c = store.clips[0]
        T = c.length
        assert store.frames(0).shape == (T, 48, 48, 3) and c.fps == 10.0
        shapes = {k: store.per_frame(0, k).shape for k in ("joint_pos", "joint_vel", "base_quat", "stance_height",
                  "arm_targets", "gripper", "loco_command", "subgoal_flags", "arm_joints")}  # fmt: skip
        J = len(registry.get("x2").actuated_joints)
        assert shapes == {"joint_pos": (T, J), "joint_vel": (T, J), "base_quat": (T, 4), "stance_height": (T,),
                          "arm_targets": (T, 14), "gripper": (T, 2), "loco_command": (T, 4),
                          "subgoal_flags": (T, 2), "arm_joints": (T, 14)}  # fmt: skip
        cmd = store.per_frame(0, "loco_command")
        assert (
            set(np.unique(cmd[:, :3])) <= {-1.0, 0.0, 1.0} and (cmd[:, 0] == 1).sum() > 20
        )  # it pushed ahead
        flags = store.per_frame(0, "subgoal_flags")
        assert (
            flags[0].tolist() == [0, 0] and flags[:, 0].max() == 1
        )  # the first subgoal is reached on the way
        with h5py.File(Path(out["store"]) / "segments" / f"{c.segment}.h5", "r") as f:
            a = f.attrs
            assert a["task"] == "cart-pushing" and a["variant"] == "default" and bool(a["success"])
            assert json.loads(a["subgoals"])["push-ahead"]["success"] is True
    rows = json.loads((Path(out["run_dir"]) / "episodes.json").read_text())
    assert [r["episode"] for r in rows] == [0, 1]


@pytest.mark.slow
def test_teleop_demonstrations_of_all_tasks_in_one_store(tmp_path):
    """--task all: the four tasks in turn, each episode the scene of that task's own collection (same seed)."""
    args = ["--synthetic", "teleop", "--size", "32", "--workers", "1", "--seed", "3", "--json"]
    out = _json(
        run_cli("collect-ego", *args, "--task", "all", "--episodes", "5", "--runs-root", str(tmp_path))
    )
    rows = json.loads((Path(out["run_dir"]) / "episodes.json").read_text())
    assert [(r["task"], r["episode"]) for r in rows] == [("bag-packing", 0), ("box-loading", 0), ("cart-pushing", 0),
                                                         ("pick-place", 0), ("bag-packing", 1)]  # fmt: skip
    one = _json(run_cli("collect-ego", *args, "--task", "cart-pushing", "--episodes", "1",
                        "--runs-root", str(tmp_path / "one")))  # fmt: skip
    with ClipStore(out["store"]) as a, ClipStore(one["store"]) as b:
        i = [r["task"] for r in rows].index("cart-pushing")
        assert {c.instruction for c in a.clips} >= {b.clips[0].instruction}
        assert np.array_equal(a.per_frame(i, "loco_command"), b.per_frame(0, "loco_command"))


def test_arm_noise_is_executed_not_recorded():
    """DART: the offset is held for 5 policy steps and drawn anew, is zero while a gripper is closed."""
    from wbvla_cli.tasks.demos import ArmNoise

    n = ArmNoise(0.05, np.random.default_rng(0))
    arm, open_, closed = np.zeros(14), np.zeros(2), np.array([1.0, 0.0])
    offs = [n(arm, open_) for _ in range(20)]
    for k in range(0, 20, 5):
        assert all(np.array_equal(offs[k], offs[j]) for j in range(k, k + 5))
    assert any(np.abs(o).max() > 0 for o in offs) and any(np.abs(o).max() == 0 for o in offs)
    assert np.array_equal(n(arm, closed), arm)


def test_loco_noise_pushes_one_flag_for_a_hold_and_only_while_walking():
    """DART on the base: a wrong flag on one axis held for 8 policy steps, drawn anew; never outside a walk."""
    from wbvla_cli.tasks.demos import LocoNoise

    walking = [True]
    n = LocoNoise(0.5, np.random.default_rng(1), lambda: walking[0])
    cmd = np.array([1.0, 0.0, 0.0, 0.7])
    outs = [n(cmd) for _ in range(80)]
    for k in range(0, 80, 8):
        assert all(np.array_equal(outs[k], outs[j]) for j in range(k, k + 8))
    pushed = [o for o in outs if not np.array_equal(o, cmd)]
    assert pushed and len(pushed) < len(outs)  # some holds clean, some pushed
    for o in pushed:
        d = np.flatnonzero(o != cmd)
        assert len(d) == 1 and d[0] < 3 and abs(o[d[0]]) == 1.0  # one flag, to -1 or +1; h* untouched
    walking[0] = False
    assert all(np.array_equal(n(cmd), cmd) for _ in range(20))  # reaching or grasping: clean
    assert np.array_equal(cmd, [1.0, 0.0, 0.0, 0.7])  # the operator's command itself is not changed
    yaw = LocoNoise(0.5, np.random.default_rng(1), lambda: True, axes=(2,))  # --loco-noise-axis yaw
    changed = {int(i) for o in (yaw(cmd) for _ in range(80)) for i in np.flatnonzero(o != cmd)}
    assert changed == {2}


@pytest.mark.slow
def test_teleop_with_arm_noise_records_the_operators_corrections(tmp_path):
    args = ["collect-ego", "--synthetic", "teleop", "--task", "cart-pushing", "--episodes", "1", "--size", "32",
            "--workers", "1", "--json"]  # fmt: skip
    gap = {}
    for noise in ("0", "0.05"):
        out = _json(run_cli(*args, "--arm-noise", noise, "--runs-root", str(tmp_path / noise)))
        with ClipStore(out["store"]) as st:
            # the measured joints follow what was executed; the recorded targets are the operator's
            gap[noise] = float(
                np.abs(st.per_frame(0, "arm_joints")[1:] - st.per_frame(0, "arm_targets")[:-1]).mean()
            )
            assert float(st.segment_attrs(0)["arm_noise"]) == float(noise)
    assert gap["0.05"] > 2 * gap["0"], gap
    # wrong flags executed on the walks: the operator steers back, so the recorded commands differ from the
    # clean run's (more of them, corrections), and the store says how it was collected
    clean = _json(run_cli(*args, "--runs-root", str(tmp_path / "clean")))
    noisy = _json(run_cli(*args, "--loco-noise", "0.5", "--loco-noise-axis", "x", "--loco-noise-axis", "yaw",
                          "--runs-root", str(tmp_path / "loco")))  # fmt: skip
    with ClipStore(clean["store"]) as a, ClipStore(noisy["store"]) as b:
        assert float(b.segment_attrs(0)["loco_noise"]) == 0.5 and float(a.segment_attrs(0)["loco_noise"]) == 0
        assert (
            b.segment_attrs(0)["loco_noise_axes"] == "x,yaw"
            and a.segment_attrs(0)["loco_noise_axes"] == "x,y,yaw"
        )
        ca, cb = a.per_frame(0, "loco_command"), b.per_frame(0, "loco_command")
        assert len(ca) != len(cb) or not np.array_equal(ca, cb)
    p = run_cli_here(
        "collect-ego", "--synthetic", "loco", "--arm-noise", "0.1", "--runs-root", str(tmp_path / "x")
    )
    assert_one_line_error(p, "--arm-noise")
    p = run_cli_here(*args[:5], "--arm-noise", "2", "--runs-root", str(tmp_path / "x"))
    assert_one_line_error(p, "--arm-noise")
    p = run_cli_here(*args[:5], "--loco-noise", "1.5", "--runs-root", str(tmp_path / "x"))
    assert_one_line_error(p, "--loco-noise")
    p = run_cli_here(
        "collect-ego", "--synthetic", "loco", "--loco-noise", "0.2", "--runs-root", str(tmp_path / "x")
    )
    assert_one_line_error(p, "--loco-noise")
    p = run_cli_here(
        *args[:5], "--loco-noise", "0.2", "--loco-noise-axis", "z", "--runs-root", str(tmp_path / "x")
    )
    assert_one_line_error(p, "--loco-noise-axis")
    assert not (tmp_path / "x").exists()


def test_bad_input(tmp_path, lmo_run):
    root = str(tmp_path / "runs")
    p = run_cli_here("eval-sim", "--metric", "tasks", "--task", "box-lodaing", "--runs-root", root)
    assert_one_line_error(p, "unknown task", "box-loading")
    p = run_cli_here(
        "eval-sim", "--metric", "tasks", "--task", "pick-place", "--variant", "height-30", "--runs-root", root
    )
    assert_one_line_error(p, "no variant", "height-25")
    p = run_cli_here(
        "eval-sim", "--metric", "tasks", "--executor", "lmo:" + str(tmp_path / "none"), "--runs-root", root
    )
    assert_one_line_error(p, "not found")
    p = run_cli_here("eval-sim", "--metric", "tasks", "--executor", "walker", "--runs-root", root)
    assert_one_line_error(p, "unknown executor")
    p = run_cli(
        "eval-sim", "--metric", "tasks", "--executor", f"lmo:{lmo_run}", "--robot", "g1", "--runs-root", root
    )
    assert p.returncode != 0 and "Traceback" not in p.stderr
    other = tmp_path / "g1_run"
    shutil.copytree(lmo_run, other, ignore=shutil.ignore_patterns("tensorboard", "checkpoints"))
    cfg = json.loads((other / "config.json").read_text())
    cfg["robot"] = "g1"
    (other / "config.json").write_text(json.dumps(cfg))
    p = run_cli_here("eval-sim", "--metric", "tasks", "--policy", str(other), "--runs-root", root)
    assert_one_line_error(p, "robot 'g1'")
    p = run_cli_here("eval-sim", "--metric", "tasks", "--policy", str(lmo_run), "--runs-root", root)
    assert_one_line_error(p, "train-lmo run, not a policy")
    p = run_cli_here(
        "eval-sim", "--metric", "tasks", "--policy", "python:nosuchmodule:make", "--runs-root", root
    )
    assert_one_line_error(p, "cannot import")
    p = run_cli_here("eval-sim", "--metric", "accuracy", "--task", "cart-pushing", "--runs-root", root)
    assert_one_line_error(p, "--metric tasks")
    p = run_cli_here("collect-ego", "--synthetic", "teleop", "--runs-root", root)
    assert_one_line_error(p, "--task")
    p = run_cli_here(
        "collect-ego",
        "--synthetic",
        "teleop",
        "--task",
        "cart-pushing",
        "--variant",
        "load-6okg",
        "--runs-root",
        root,
    )
    assert_one_line_error(p, "no variant", "load-60kg")
    p = run_cli_here("collect-ego", "--synthetic", "loco", "--task", "cart-pushing", "--runs-root", root)
    assert_one_line_error(p, "--synthetic teleop")
    assert not (tmp_path / "runs").exists() or not any((tmp_path / "runs").rglob("COMPLETE"))


@pytest.mark.parametrize(
    ("reason", "kind"),
    [
        ("time limit (60 s) reached before grasp-bag", "timed out before grasp-bag"),
        (
            "time limit (60 s) reached before grasp-bag: missed grasp: a hand came within 0.07 m of a grasp point",
            "timed out before grasp-bag (missed grasp)",
        ),
        (
            "time limit (45 s) reached before push-ahead: held, not completed: a grasp held at some point",
            "timed out before push-ahead (held, not completed)",
        ),
        ("the robot fell", "fell"),
        ("arm target out of range: l_shoulder = 3.100 rad, limits [-2.00, 2.00]", "arm target out of range"),
        ("the policy raised ValueError: boom", "policy error"),
        ("", ""),
    ],
)
def test_failure_reasons_are_grouped_by_kind(reason, kind):
    from wbvla_cli.tasks.evaluate import failure_kind

    assert failure_kind(reason) == kind
