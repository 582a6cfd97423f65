from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from wbvla_cli import fsutil
from wbvla_cli.errors import RunError
from wbvla_cli.runs import COMPLETE_MARKER, Run, RunInfo, open_parent, read_metrics


def _run(tmp_path, stage="lam", kind="loco", name="t"):
    return Run.create(tmp_path, stage, name, {"a": 1}, kind=kind, argv=["wbvla", stage])


def test_layout_manifest_and_hashes(tmp_path):
    run = _run(tmp_path)
    with run.artifact("out/data.bin") as tmp:
        tmp.write_bytes(b"x" * 1000)
    run.log_metrics(1, loss=0.5)
    run.save_checkpoint(1, {"w": np.arange(4.0)}, {"opt": "sgd"})
    run.finish({"loss": 0.5})
    m = json.loads((run.path / "manifest.json").read_text())
    assert (
        m["schema_version"] == 1 and m["stage"] == "lam" and m["kind"] == "loco" and m["status"] == "complete"
    )
    assert m["argv"] == ["wbvla", "lam"] and m["start_time"] and m["end_time"]
    outs = {o["path"]: o for o in m["outputs"]}
    assert outs["out/data.bin"]["sha256"] == fsutil.sha256_file(run.path / "out/data.bin")
    assert {"config.json", "metrics.jsonl", "checkpoints/latest"} <= set(outs)
    assert json.loads((run.path / COMPLETE_MARKER).read_text())["manifest_sha256"] == fsutil.sha256_file(
        run.path / "manifest.json"
    )
    assert run.path.parent == tmp_path / "lam" and run.path.name.endswith("-t")


def test_never_overwrites_existing_run(tmp_path):
    a, b = _run(tmp_path), _run(tmp_path)
    assert a.path != b.path and a.path.exists() and b.path.exists()
    assert json.loads((a.path / "config.json").read_text()) == {"a": 1}


def test_checkpoint_round_trip_is_exact_and_keeps_latest(tmp_path):
    run = _run(tmp_path)
    rng = np.random.default_rng(0)
    for step in range(1, 6):
        w = rng.standard_normal((3, 5))
        run.save_checkpoint(step, {"w": w, "b": np.float32([step])}, {"lr": 0.1 * step}, keep=2)
    ck = run.latest_checkpoint()
    assert ck.step == 5 and ck.state["lr"] == pytest.approx(0.5)
    np.testing.assert_array_equal(ck.tensors["w"], w)  # rtol=0, atol=0
    assert len(list((run.path / "checkpoints").glob("ckpt-*.safetensors"))) == 2


def test_torch_tensors_checkpoint(tmp_path):
    torch = pytest.importorskip("torch")
    run = _run(tmp_path)
    t = torch.randn(4, 3)
    run.save_checkpoint(7, {"w": t}, {})
    np.testing.assert_array_equal(run.latest_checkpoint().tensors["w"], t.numpy())


def test_resume_reopens_incomplete_run_only(tmp_path):
    run = _run(tmp_path)
    run.log_metrics(1, x=1)
    run.log_metrics(2, x=2)
    run.log_metrics(3, x=3)
    again = Run.resume(run.path, "lam")
    again.truncate_metrics(2)
    assert [m["step"] for m in again.read_metrics()] == [1, 2]
    assert len(json.loads((run.path / "manifest.json").read_text())["resumes"]) == 1
    with pytest.raises(RunError, match="not 'sim'"):
        Run.resume(run.path, "sim")
    again.finish()
    with pytest.raises(RunError, match="already complete"):
        Run.resume(run.path, "lam")


def test_parent_refusals(tmp_path):
    incomplete = _run(tmp_path, name="inc")
    with pytest.raises(RunError, match="incomplete"):
        open_parent(incomplete.path, "lam")
    done = _run(tmp_path, name="done")
    done.write_json("result.json", {"ok": True})
    done.finish()
    assert open_parent(done.path, "lam", "loco").kind == "loco"
    with pytest.raises(RunError, match="expected a 'vla' run"):
        open_parent(done.path, "vla")
    with pytest.raises(RunError, match="expected kind mani"):
        open_parent(done.path, "lam", "mani")
    with pytest.raises(RunError, match="not a wbvla run"):
        open_parent(tmp_path, "lam")
    with pytest.raises(RunError, match="not found"):
        open_parent(tmp_path / "nope", "lam")
    info = RunInfo.load(done.path)
    assert info.artifact("result.json").name == "result.json"
    (done.path / "result.json").write_text("tampered")
    with pytest.raises(RunError, match="sha256"):
        info.artifact("result.json")


def test_torn_metrics_line_is_skipped(tmp_path):
    run = _run(tmp_path)
    run.log_metrics(1, x=1)
    with open(run.path / "metrics.jsonl", "a") as fh:
        fh.write('{"step": 2, "x"')
    assert read_metrics(run.path) == [{"step": 1, "x": 1}]


_WRITER = """
import sys, time
from wbvla_cli import fsutil
with fsutil.atomic_path(sys.argv[1]) as tmp:
    with open(tmp, "wb") as fh:
        for i in range(10_000):
            fh.write(b"x" * 4096)
            fh.flush()
            if i == 10:
                print("writing", flush=True)
            time.sleep(0.001)
"""


def test_killed_writer_leaves_no_complete_looking_file(tmp_path):
    final = tmp_path / "artifact.bin"
    proc = subprocess.Popen([sys.executable, "-c", _WRITER, str(final)], stdout=subprocess.PIPE, text=True)
    assert proc.stdout.readline().strip() == "writing"
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait(timeout=10)
    time.sleep(0.05)
    assert not final.exists()
    leftovers = [p.name for p in tmp_path.iterdir()]
    assert leftovers and all(n.startswith(fsutil.TMP_PREFIX) for n in leftovers)


def test_failed_write_removes_temporary(tmp_path):
    with pytest.raises(RuntimeError):
        with fsutil.atomic_path(tmp_path / "a.json") as tmp:
            tmp.write_text("partial")
            raise RuntimeError("boom")
    assert list(tmp_path.iterdir()) == []


def test_manifest_names_the_program_not_where_it_is_installed(tmp_path):
    from wbvla_cli.runs import portable_argv

    assert portable_argv(["/opt/x/venv/bin/wbvla", "rrg", "--json"]) == ["wbvla", "rrg", "--json"]
    assert portable_argv(["/home/u/src/wbvla_cli/__main__.py", "train-lmo"]) == ["wbvla", "train-lmo"]
    assert (
        portable_argv(["/usr/bin/python3", "-c", "x"]) == ["python3", "-c", "x"] and portable_argv([]) == []
    )
    run = Run.create(tmp_path, "lam", "n", {"a": 1}, argv=["/abs/path/wbvla", "train-lam"])
    assert json.loads((run.path / "manifest.json").read_text())["argv"] == ["wbvla", "train-lam"]
