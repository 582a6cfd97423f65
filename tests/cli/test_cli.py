from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from tests.conftest import assert_one_line_error, run_cli, run_cli_here

FAST = ["--stand-seconds", "1", "--quiet"]


def _only_run(root: Path, stage: str = "sim") -> Path:
    runs = sorted((root / stage).iterdir())
    assert len(runs) == 1, runs
    return runs[0]


def test_help_lists_stages():
    proc = run_cli("--help", check=True)
    assert "sim" in proc.stdout and "robots" in proc.stdout
    assert "--runs-root" in run_cli("sim", "--help", check=True).stdout


def test_python_m_and_version():
    proc = subprocess.run(
        [sys.executable, "-m", "wbvla_cli", "--version"], capture_output=True, text=True, check=True
    )
    assert proc.stdout.startswith("wbvla ")


def test_robots_json():
    proc = run_cli("robots", "--json", check=True)
    data = json.loads(proc.stdout)
    x2 = next(r for r in data["robots"] if r["name"] == "x2")
    assert len(x2["groups"]["legs"]) == 12 and 30 < x2["mass_kg"] < 40


def test_sim_end_to_end_writes_a_complete_run(tmp_path):
    proc = run_cli(
        "sim",
        "--runs-root",
        str(tmp_path),
        "--name",
        "e2e",
        "--json",
        "--video-size",
        "64",
        *FAST,
        check=True,
    )
    out = json.loads(proc.stdout)  # exactly one JSON object on stdout
    run = Path(out["run_dir"])
    assert run == _only_run(tmp_path) and run.name.endswith("-e2e")
    assert out["falls"] == 0 and out["squat_depth_m_min"] >= 0.2
    for f in (
        "COMPLETE",
        "manifest.json",
        "config.json",
        "metrics.jsonl",
        "summary.json",
        "trajectory.npz",
        "com.png",
        "head_camera.mp4",
        "head_camera_sheet.png",
    ):
        assert (run / f).is_file(), f
    assert (run / "head_camera.mp4").read_bytes()[4:8] == b"ftyp"
    assert (run / "com.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    cfg = json.loads((run / "config.json").read_text())
    assert cfg["robot"] == "x2" and cfg["stand_s"] == 1.0 and cfg["video_size"] == 64
    manifest = json.loads((run / "manifest.json").read_text())
    assert {o["path"] for o in manifest["outputs"]} >= {"head_camera.mp4", "summary.json"}


def test_config_file_and_override(tmp_path):
    cfgf = tmp_path / "sim.yaml"
    cfgf.write_text("motion: stand\nstand_s: 2.0\nvideo: false\nnum_envs: 3\n")
    proc = run_cli(
        "sim",
        "--runs-root",
        str(tmp_path / "runs"),
        "--config",
        str(cfgf),
        "--stand-seconds",
        "0.5",
        "--json",
        "--quiet",
        check=True,
    )
    out = json.loads(proc.stdout)
    cfg = json.loads((Path(out["run_dir"]) / "config.json").read_text())
    assert cfg["motion"] == "stand" and cfg["stand_s"] == 0.5 and cfg["num_envs"] == 3  # CLI beats file
    assert out["sim_seconds"] == 0.5 and not (Path(out["run_dir"]) / "head_camera.mp4").exists()


@pytest.mark.parametrize(
    "args, fragments",
    [
        (["sim", "--robot", "x3"], ["unknown robot", "x2"]),
        (["sim", "--num-envs", "-4"], ["num_envs"]),
        (["sim", "--squat-drop", "0.5"], ["no squat posture"]),
        (["sim", "--num-envs", "many"], ["--num-envs"]),
        (["sim", "--motion", "jump"], ["jump"]),
        (["sim", "--config", "missing.yaml"], ["not found"]),
        (["sim", "--device", "tpu"], ["--device"]),
        (["sim", "--name", "bad/name"], ["bad run name"]),
        (["sim", "--robot", "nospec.yaml"], ["not found"]),
        (["sim", "--no-such-option"], ["no-such-option"]),
        (["robots", "x3"], ["unknown robot"]),
    ],
)
def test_user_errors_are_one_line(tmp_path, monkeypatch, args, fragments):
    monkeypatch.chdir(tmp_path)  # relative paths (missing.yaml) resolve there
    proc = run_cli_here(*args, "--runs-root", str(tmp_path)) if args[0] == "sim" else run_cli_here(*args)
    assert_one_line_error(proc, *fragments)
    assert not (tmp_path / "sim").exists() or not any((tmp_path / "sim").iterdir())


def test_bad_config_files(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("stand_s: [1,\n")
    assert_one_line_error(
        run_cli("sim", "--config", str(bad), "--runs-root", str(tmp_path)), "not valid YAML"
    )
    unk = tmp_path / "unk.json"
    unk.write_text('{"stand_seconds": 3}')
    assert_one_line_error(
        run_cli_here("sim", "--config", str(unk), "--runs-root", str(tmp_path)), "stand_seconds"
    )
    unreadable = tmp_path / "dir.yaml"
    unreadable.mkdir()
    assert_one_line_error(
        run_cli("sim", "--config", str(unreadable), "--runs-root", str(tmp_path)), "cannot be read"
    )


def test_resume_refusals(tmp_path):
    out = json.loads(
        run_cli(
            "sim",
            "--runs-root",
            str(tmp_path),
            "--motion",
            "stand",
            "--no-video",
            "--json",
            *FAST,
            check=True,
        ).stdout
    )
    assert_one_line_error(run_cli_here("sim", "--resume", out["run_dir"]), "already complete")
    assert_one_line_error(run_cli_here("sim", "--resume", str(tmp_path / "nope")), "not found")
    assert_one_line_error(run_cli_here("sim", "--resume", str(tmp_path)), "not a wbvla run")


def _wait_for(path: Path, proc: subprocess.Popen, timeout: float = 120, entry: bool = False) -> None:
    """Until ``path`` exists (with ``entry``: and holds something: a stage's folder before its first run's)."""
    t0 = time.time()
    while not path.exists() or (entry and next(path.iterdir(), None) is None):
        if proc.poll() is not None:
            raise AssertionError(f"process ended before {path} appeared: {proc.stderr.read()}")
        if time.time() - t0 > timeout:
            raise AssertionError(f"{path} did not appear")
        time.sleep(0.02)


@pytest.mark.slow
def test_killed_run_is_incomplete_and_resume_matches_uninterrupted(tmp_path):
    args = ["sim", "--num-envs", "48", "--stand-seconds", "4", "--no-video", "--quiet", "--seed", "3"]
    env = {**os.environ, "MUJOCO_GL": "egl"}
    killed_root = tmp_path / "killed"
    proc = subprocess.Popen(
        [sys.executable, "-m", "wbvla_cli", *args, "--runs-root", str(killed_root)],
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    _wait_for(killed_root / "sim", proc, entry=True)  # the stage's folder is made before the run's inside it
    run = next((killed_root / "sim").iterdir())
    _wait_for(run / "checkpoints" / "latest", proc)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait(timeout=30)
    assert not (run / "COMPLETE").exists()
    assert not (run / "summary.json").exists() and not (run / "trajectory.npz").exists()
    assert all(
        not p.name.endswith(".safetensors") or p.stat().st_size > 0 for p in (run / "checkpoints").iterdir()
    )
    # a later stage would refuse it
    from wbvla_cli.errors import RunError
    from wbvla_cli.runs import open_parent, read_metrics

    with pytest.raises(RunError, match="incomplete"):
        open_parent(run, "sim")
    # options that differ from the stored config are refused on resume
    assert_one_line_error(run_cli_here("sim", "--resume", str(run), "--num-envs", "2"), "stored config")
    resumed = json.loads(run_cli("sim", "--resume", str(run), "--json", "--quiet", check=True).stdout)
    assert resumed["run_dir"] == str(run) and (run / "COMPLETE").exists()
    manifest = json.loads((run / "manifest.json").read_text())
    assert len(manifest["resumes"]) == 1
    steps = [m["step"] for m in read_metrics(run)]
    assert steps == sorted(set(steps))  # no duplicated steps after the resume
    fresh = json.loads(run_cli(*args, "--runs-root", str(tmp_path / "fresh"), "--json", check=True).stdout)
    a = np.load(run / "trajectory.npz")
    b = np.load(Path(fresh["run_dir"]) / "trajectory.npz")
    for k in ("pelvis_z", "com", "qpos_env0"):
        np.testing.assert_array_equal(a[k], b[k])
    assert {k: v for k, v in resumed.items() if k != "run_dir"} == {
        k: v for k, v in fresh.items() if k != "run_dir"
    }


def test_progress_and_summary_without_quiet(tmp_path):
    proc = run_cli(
        "sim", "--runs-root", str(tmp_path), "--stand-seconds", "0.5", "--video-size", "32", check=True
    )
    assert "render head camera" in proc.stderr and "done" in proc.stderr
    assert proc.stdout.strip() == ""  # human output goes to stderr; stdout stays for --json
