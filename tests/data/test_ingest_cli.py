"""`wbvla collect-ego --video/--labels/--camera` through the real CLI."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from tests.conftest import assert_one_line_error, run_cli_here
from tests.data.helpers import loco_frames, truncated_copy, write_cv2, write_h264
from wbvla_cli.data.store import ClipStore
from wbvla_cli.data.video import decode_only


@pytest.fixture(scope="module")
def videos(tmp_path_factory):
    d = tmp_path_factory.mktemp("videos")
    frames, prims = loco_frames(n_clips=4, size=160, fps=30.0, seconds=1.5)
    paths = {
        "h264": write_h264(d / "walk_h264.mp4", frames, 30.0),
        "mp4v": write_cv2(d / "walk_mp4v.mp4", frames[:60], 30.0, "mp4v", size=(320, 240)),
        "mjpg": write_cv2(d / "walk_mjpg.avi", frames[60:], 25.0, "MJPG", size=(240, 320)),
    }
    return d, paths, prims


@pytest.mark.slow
def test_every_decoded_frame_is_kept_and_bad_files_are_named(cli, videos, tmp_path):
    d, paths, _ = videos
    bad = tmp_path / "bad"
    bad.mkdir()
    trunc = truncated_copy(paths["h264"], bad / "truncated.mp4", 0.6)
    empty = bad / "empty.mov"
    empty.write_bytes(b"")
    junk = bad / "junk.avi"
    junk.write_bytes(b"not a video at all" * 100)
    proc = cli(
        "collect-ego",
        "--video",
        str(d),
        "--video",
        str(trunc),
        "--video",
        str(empty),
        "--video",
        str(junk),
        "--fps",
        "0",
        "--runs-root",
        str(tmp_path / "runs"),
        "--json",
    )
    assert proc.returncode == 3, proc.stderr  # scripts notice the failed inputs
    out = json.loads(proc.stdout)
    assert sorted(out["failed"]) == sorted(str(p) for p in (trunc, empty, junk))
    err = proc.stderr
    assert "Traceback" not in err
    for name, why in (
        ("truncated.mp4", "truncated"),
        ("empty.mov", "zero-length"),
        ("junk.avi", "cannot be opened"),
    ):
        assert any(name in ln and why in ln for ln in err.splitlines() if ln.startswith("error: ")), err
    decoded = sum(decode_only(p) for p in paths.values())
    assert out["frames"] == decoded  # --fps 0: every frame OpenCV decodes, none more
    with ClipStore(out["store"]) as s:
        assert s.height == s.width == 128
        assert len({c.source_sha256 for c in s.clips}) == 3
        per_source = {}
        for i, c in enumerate(s.clips):
            per_source[c.source] = per_source.get(c.source, 0) + c.length
            assert s.frames(i).shape == (c.length, 128, 128, 3)
        for p in paths.values():
            assert per_source[str(p)] == decode_only(p)
        mj = [c for c in s.clips if c.source.endswith(".avi")]
        assert mj and all(c.fps == pytest.approx(25.0) for c in mj)
    manifest = json.loads((tmp_path / "runs" / "collect-ego").glob("*/manifest.json").__next__().read_text())
    assert manifest["kind"] == "loco" and manifest["summary"]["failed"]
    assert list((tmp_path / "runs" / "collect-ego").glob("*/COMPLETE"))


@pytest.mark.slow
def test_resample_resize_and_skip_by_hash(cli, videos, tmp_path):
    _, paths, _ = videos
    copy = tmp_path / "same_content.mp4"
    shutil.copy(paths["h264"], copy)
    proc = cli(
        "collect-ego",
        "--video",
        str(paths["h264"]),
        "--video",
        str(copy),
        "--fps",
        "10",
        "--size",
        "64",
        "--runs-root",
        str(tmp_path / "runs"),
        "--json",
    )
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout)
    n_src = decode_only(paths["h264"])
    assert abs(out["frames"] - n_src / 3) <= 1  # 30 -> 10 fps, the copy skipped by its sha256
    ingest = json.loads((tmp_path / "runs" / "collect-ego").glob("*/ingest.json").__next__().read_text())
    assert [r["status"] for r in ingest] == ["ingested", "skipped"]
    with ClipStore(out["store"]) as s:
        assert (s.height, s.width) == (64, 64)
        assert all(c.fps == pytest.approx(10.0) for c in s.clips)
        ts = np.concatenate([s.timestamps(i) for i in range(len(s))])
        assert np.allclose(np.diff(np.sort(ts)), 0.1, atol=0.02)


@pytest.mark.slow
def test_labels_segment_clips_and_bad_rows_are_named(cli, videos, tmp_path):
    _, paths, prims = videos
    v = paths["h264"]
    good = tmp_path / "labels.csv"
    good.write_text(
        "video,start,end,primitive\n"
        f"{v.name},0.0,1.5,{prims[0]}\n"
        f"{v.name},1.5,3.0,{prims[1].replace('-', '_')}\n"
        f"{v.name},00:03.0,00:04.5,{prims[2]}\n"
    )
    proc = cli(
        "collect-ego",
        "--video",
        str(v),
        "--labels",
        str(good),
        "--runs-root",
        str(tmp_path / "runs"),
        "--json",
    )
    assert proc.returncode == 0, proc.stderr
    with ClipStore(json.loads(proc.stdout)["store"]) as s:
        assert [c.primitive for c in s.clips] == prims[:3]
        assert [c.length for c in s.clips] == [45, 45, 45]
        assert all(c.confidence == 1.0 for c in s.clips)
    bad = tmp_path / "bad.csv"
    bad.write_text(f"video,start,end,primitive\n{v.name},0,1,advance\n{v.name},2.0,1.0,retreat\n")
    proc = run_cli_here(
        "collect-ego", "--video", str(v), "--labels", str(bad), "--runs-root", str(tmp_path / "r2")
    )
    assert_one_line_error(proc, "bad.csv row 3", "start < end")
    assert not (tmp_path / "r2").exists()
    bad.write_text(f'[{{"video": "{v.name}", "start": 0, "end": 1, "primitive": "moonwalk"}}]')
    bad_json = bad.with_suffix(".json")
    bad.rename(bad_json)
    proc = run_cli_here(
        "collect-ego", "--video", str(v), "--labels", str(bad_json), "--runs-root", str(tmp_path / "r2")
    )
    assert_one_line_error(proc, "bad.json row 1", "moonwalk")


def test_missing_camera_and_bad_options_are_one_line(cli, tmp_path):
    proc = run_cli_here("collect-ego", "--camera", "9", "--duration", "1", "--runs-root", str(tmp_path / "r"))
    assert_one_line_error(proc, "camera 9 cannot be opened")
    assert not (tmp_path / "r").exists()
    assert_one_line_error(cli("collect-ego", "--runs-root", str(tmp_path / "r")), "give one of")
    assert_one_line_error(
        cli("collect-ego", "--synthetic", "fly", "--runs-root", str(tmp_path / "r")), "loco, mani or teleop"
    )
    assert_one_line_error(
        cli("collect-ego", "--video", str(tmp_path / "none"), "--runs-root", str(tmp_path / "r")),
        "video not found",
    )
    (tmp_path / "emptydir").mkdir()
    assert_one_line_error(
        cli("collect-ego", "--video", str(tmp_path / "emptydir"), "--runs-root", str(tmp_path / "r")),
        "no video files",
    )
    assert_one_line_error(cli("collect-ego", "--inspect", str(tmp_path / "none")), "clip store not found")
    assert not (tmp_path / "r").exists()


def test_capture_records_a_source_for_its_duration(videos, tmp_path):
    """The camera path on a stand-in source: frames, measured rate and labels (no camera on CI)."""
    import cv2

    from wbvla_cli.data.ingest import IngestOptions, capture_camera
    from wbvla_cli.data.store import StoreWriter

    _, paths, _ = videos
    w = StoreWriter(tmp_path / "s", 64, 64)
    res = capture_camera(w, 0, 30.0, IngestOptions(size=64), source=cv2.VideoCapture(str(paths["h264"])))
    assert res.status == "ingested" and res.frames == decode_only(paths["h264"])
    with ClipStore(tmp_path / "s") as s:
        assert sum(c.length for c in s.clips) == res.frames
        assert all(c.source_kind == "camera" for c in s.clips)


@pytest.mark.slow
def test_a_shell_glob_after_one_video_flag_ingests_every_file(cli, videos, tmp_path):
    """``wbvla collect-ego --video clips/*.mp4``: the shell passes several paths after one flag."""
    d, paths, _ = videos
    proc = cli("collect-ego", "--video", *[str(p) for p in paths.values()], "--fps", "0",
               "--runs-root", str(tmp_path / "runs"), "--json", "--quiet")  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout)
    ingest = json.loads((Path(out["run_dir"]) / "ingest.json").read_text())
    assert sorted(r["path"] for r in ingest) == sorted(str(p) for p in paths.values())
    assert all(r["status"] == "ingested" for r in ingest) and out["failed"] == []
