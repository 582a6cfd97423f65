"""`wbvla collect-ego --synthetic`, `--inspect`, and a killed run resumed."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from wbvla_cli.data.store import ClipStore


@pytest.mark.slow
def test_synthetic_loco_and_inspect(cli, tmp_path):
    proc = cli(
        "collect-ego", "--synthetic", "loco", "--clips", "9", "--runs-root", str(tmp_path / "r"), "--json"
    )
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout)
    assert set(out) == {"run_dir", "store", "clips", "frames", "failed"}
    assert out["clips"] == 9 and out["frames"] == 9 * 45 and out["failed"] == []
    for f in ("contact_sheet.png", "summary.json", "ingest.json", "COMPLETE"):
        assert (tmp_path / "r" / "collect-ego").glob(f"*/{f}").__next__().is_file()
    proc = cli("collect-ego", "--inspect", out["run_dir"], "--json")
    summ = json.loads(proc.stdout)
    assert set(summ) == {"clips", "frames", "hours", "primitives", "sources"}
    assert summ["primitives"]["advance"] == 2 and sum(summ["primitives"].values()) == 9
    assert summ["sources"] == 9 and summ["hours"] == pytest.approx(9 * 3.0 / 3600)
    sheet = tmp_path / "sheet.png"
    proc = cli("collect-ego", "--inspect", out["store"], "--out", str(sheet))
    assert proc.returncode == 0 and "advance" in proc.stderr + proc.stdout and sheet.stat().st_size > 1000
    with ClipStore(out["store"]) as s:
        c = s.clips[0]
        assert c.has_camera_pose and s.per_frame(0, "camera_pose").shape == (45, 7)
        assert c.intrinsics is not None and c.source_kind == "synthetic"


@pytest.mark.slow
def test_synthetic_mani(cli, tmp_path):
    proc = cli(
        "collect-ego",
        "--synthetic",
        "mani",
        "--clips",
        "3",
        "--clip-seconds",
        "2",
        "--runs-root",
        str(tmp_path / "r"),
        "--json",
    )
    assert proc.returncode == 0, proc.stderr
    with ClipStore(json.loads(proc.stdout)["store"]) as s:
        assert all(c.domain == "mani" and c.has_arm_joints and c.instruction for c in s.clips)
        assert s.per_frame(0, "arm_joints").shape == (30, 14)


@pytest.mark.slow
def test_killed_run_leaves_complete_clips_and_resume_finishes(tmp_path):
    runs = tmp_path / "r"
    cmd = [
        sys.executable,
        "-m",
        "wbvla_cli",
        "collect-ego",
        "--synthetic",
        "loco",
        "--clips",
        "48",
        "--workers",
        "1",
        "--runs-root",
        str(runs),
        "--quiet",
    ]
    proc = subprocess.Popen(
        cmd, env={**os.environ, "MUJOCO_GL": "egl"}, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL
    )
    deadline = time.time() + 120
    run_dir = None
    while time.time() < deadline:
        found = list(runs.glob("collect-ego/*/store/segments/*.h5"))
        if len(found) >= 3:
            run_dir = found[0].parents[2]
            break
        time.sleep(0.05)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    assert run_dir is not None
    assert not (run_dir / "COMPLETE").exists()
    with ClipStore(run_dir / "store") as s:  # readable, and every clip in it is whole
        n_before = len(s)
        assert 0 < n_before < 48
        for i in range(n_before):
            assert s.frames(i).shape == (45, 128, 128, 3)
    proc = subprocess.run(
        [sys.executable, "-m", "wbvla_cli", "collect-ego", "--resume", str(run_dir), "--json", "--quiet"],
        env={**os.environ, "MUJOCO_GL": "egl"},
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 0, proc.stderr
    assert json.loads(proc.stdout)["clips"] == 48
    with ClipStore(run_dir / "store") as s:
        ids = [c.clip_id for c in s.clips]
        assert len(set(ids)) == 48  # nothing generated twice
        assert sorted(int(i.rsplit("-", 1)[1]) for i in ids) == list(range(48))
    ingest = json.loads((run_dir / "ingest.json").read_text())
    assert ingest[0]["status"] == "skipped" and ingest[0]["clips"] == n_before
    assert not list((run_dir / "store").rglob(".tmp-*"))
    assert np.isfinite(json.loads((run_dir / "summary.json").read_text())["hours"])
