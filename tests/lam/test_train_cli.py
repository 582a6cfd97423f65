"""`wbvla train-lam` and `wbvla rrg` through the real CLI; DDP with gloo; NaN handling."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np
import pytest

from tests.conftest import TINY, assert_one_line_error, run_cli_here


@pytest.fixture(scope="module")
def loco_run(loco_store, tmp_path_factory):
    from tests.conftest import run_cli

    root = tmp_path_factory.mktemp("runs")
    proc = run_cli(
        "train-lam",
        "--kind",
        "loco",
        "--data",
        str(loco_store),
        "--steps",
        "30",
        *TINY,
        "--runs-root",
        str(root),
        "--json",
    )
    assert proc.returncode == 0, proc.stderr
    return json.loads(proc.stdout)


@pytest.mark.slow
def test_train_lam_writes_a_complete_run(loco_run):
    from pathlib import Path

    d = Path(loco_run["run_dir"])
    for f in ("lam.safetensors", "lam.json", "curves.png", "metrics.jsonl", "COMPLETE"):
        assert (d / f).is_file(), f
    meta = json.loads((d / "lam.json").read_text())
    assert (
        meta["kind"] == "loco" and meta["arch"]["latent_tokens"] == 4 and meta["arch"]["codebook_size"] == 16
    )
    assert loco_run["steps"] == 30 and np.isfinite(loco_run["val_rrg"])
    metrics = [json.loads(x) for x in (d / "metrics.jsonl").read_text().splitlines()]
    assert {"mse", "base_mse", "perplexity", "code_usage", "restarted"} <= set(metrics[0])
    assert json.loads((d / "manifest.json").read_text())["kind"] == "loco"


@pytest.mark.slow
def test_rrg_table_and_json(cli, loco_run, loco_store, mani_store, tmp_path):
    proc = cli(
        "rrg",
        "--lam",
        loco_run["run_dir"],
        "--lam",
        f"again={loco_run['run_dir']}",
        "--data",
        str(loco_store),
        "--data",
        str(mani_store),
        "--split",
        "all",
        "--runs-root",
        str(tmp_path),
        "--json",
    )
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout)
    assert set(out["lams"]) == {"loco", "again"}
    r = out["lams"]["loco"]
    assert {"overall", "per_primitive", "nmi", "code_usage"} <= set(r)
    assert {"advance", "turn-left", "manipulate"} <= set(r["per_primitive"])
    assert r == out["lams"]["again"]  # deterministic evaluation
    assert 0 <= r["nmi"] <= 1 and 0 < r["code_usage"] <= 1
    d = tmp_path / "rrg"
    run = next(d.iterdir())
    for f in ("table.md", "table.csv", "results.json", "rrg.png", "retrieval-loco.png", "COMPLETE"):
        assert (run / f).is_file(), f
    assert "advance" in (run / "table.md").read_text()


def test_rrg_is_computed_against_the_copy_baseline(loco_store):
    from wbvla_cli.lam.rrg import nmi, purity
    from wbvla_cli.lam.train import rrg

    assert rrg(np.array([2.0, 2.0]), np.array([1.0, 1.0])) == 0.5
    assert rrg(np.array([1.0]), np.array([1.0])) == 0.0
    a = np.array([0, 0, 1, 1, 2, 2])
    assert nmi(a, np.array(list("aabbcc"))) == pytest.approx(1.0)
    assert nmi(np.zeros(6, int), np.array(list("aabbcc"))) == 0.0
    assert purity(np.array([0, 0, 0, 1]), np.array(list("aabb"))) == 0.75


def test_bad_inputs_are_one_line(loco_store, mani_store, loco_run, tmp_path):
    cli = run_cli_here  # refused before any work: in this process
    r = str(tmp_path / "r")
    assert_one_line_error(
        cli(
            "train-lam", "--kind", "loco", "--data", str(loco_store), "--image-size", "128", "--runs-root", r
        ),
        "64x64",
        "128",
    )
    assert_one_line_error(
        cli("train-lam", "--kind", "loco", "--data", str(mani_store), *TINY, "--runs-root", r),
        "no loco clips",
    )
    assert_one_line_error(
        cli("train-lam", "--kind", "mani", "--data", str(loco_store), *TINY, "--runs-root", r),
        "no mani clips",
    )
    notdino = tmp_path / "notdino"
    notdino.mkdir()
    (notdino / "config.json").write_text('{"model_type": "vit"}')
    assert_one_line_error(
        cli(
            "train-lam",
            "--kind",
            "loco",
            "--data",
            str(loco_store),
            *TINY,
            "--backbone",
            "dinov2",
            "--backbone-path",
            str(notdino),
            "--runs-root",
            r,
        ),
        "not a DINOv2",
    )
    assert_one_line_error(
        cli("train-lam", "--kind", "walk", "--data", str(loco_store), "--runs-root", r),
        "loco, mani or shared",
    )
    assert not (tmp_path / "r").exists()
    from wbvla_cli.errors import RunError
    from wbvla_cli.lam.train import load_lam

    with pytest.raises(RunError, match="kind 'loco'; expected kind mani"):
        load_lam(loco_run["run_dir"], kind="mani")


@pytest.mark.slow
def test_shared_balances_domains_and_records_its_kind(cli, loco_store, mani_store, tmp_path):
    from wbvla_cli.data.store import ClipStore
    from wbvla_cli.lam.data import PairBatches

    stores = [ClipStore(loco_store), ClipStore(mani_store)]
    b = PairBatches(stores, "shared", (0.5, 1.0), seed=0).batch(0, 16)
    domains = [stores[s].clips[c].domain for s, c in zip(b.store, b.clip, strict=True)]
    assert domains.count("loco") == domains.count("mani") == 8
    proc = cli(
        "train-lam",
        "--kind",
        "shared",
        "--data",
        str(loco_store),
        "--data",
        str(mani_store),
        "--steps",
        "4",
        *TINY,
        "--runs-root",
        str(tmp_path),
        "--json",
    )
    assert proc.returncode == 0, proc.stderr
    assert json.loads(proc.stdout)["kind"] == "shared"


@pytest.mark.slow
def test_ddp_with_gloo_matches_one_process(loco_store, tmp_path):
    from safetensors.numpy import load_file

    common = [
        "train-lam",
        "--kind",
        "loco",
        "--data",
        str(loco_store),
        "--steps",
        "6",
        "--minutes",
        "30",  # not reached; the budget's clock is broadcast from rank 0 every step (the schedule reads it)
        *TINY,
        "--json",
        "--quiet",
    ]
    env = {**os.environ, "MUJOCO_GL": "egl", "OMP_NUM_THREADS": "1"}
    one = subprocess.run(
        [sys.executable, "-m", "wbvla_cli", *common, "--runs-root", str(tmp_path / "one")],
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert one.returncode == 0, one.stderr
    two = subprocess.run(
        [
            sys.executable,
            "-m",
            "torch.distributed.run",
            "--nproc_per_node",
            "2",
            "--master_port",
            "29517",
            "-m",
            "wbvla_cli",
            *common,
            "--runs-root",
            str(tmp_path / "two"),
        ],
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert two.returncode == 0, two.stderr
    a = json.loads(one.stdout)
    b = json.loads([ln for ln in two.stdout.splitlines() if ln.startswith("{")][0])
    assert b["world_size"] == 2 and a["world_size"] == 1
    assert len(list((tmp_path / "two" / "train-lam").iterdir())) == 1  # rank 0 alone writes
    wa = load_file(os.path.join(a["run_dir"], "lam.safetensors"))
    wb = load_file(os.path.join(b["run_dir"], "lam.safetensors"))
    assert wa.keys() == wb.keys()
    for k in wa:
        np.testing.assert_allclose(wa[k], wb[k], atol=2e-4, rtol=1e-3, err_msg=k)


def test_nan_loss_stops_and_keeps_the_last_good_checkpoint(loco_store, tmp_path, monkeypatch):
    import torch

    from wbvla_cli.cli.common import UI, Common
    from wbvla_cli.lam import train as T
    from wbvla_cli.lam.config import TrainLamConfig
    from wbvla_cli.runs import Run, latest_checkpoint

    cfg = TrainLamConfig(
        kind="loco",
        data=(str(loco_store),),
        width=32,
        depth=1,
        decoder_depth=1,
        heads=2,
        batch_size=8,
        image_size=64,
        patch=16,
        code_dim=8,
        steps=20,
        checkpoint_every=5,
        val_every=100,
        threads=1,
    )
    run = Run.create(tmp_path, "train-lam", "nan", {})
    calls = {"n": 0}
    real = T.vq_loss

    def poisoned(out, target, a, b):
        calls["n"] += 1
        losses = real(out, target, a, b)
        if calls["n"] == 8:
            losses["loss"] = losses["loss"] * torch.tensor(float("nan"))
        return losses

    monkeypatch.setattr(T, "vq_loss", poisoned)
    with pytest.raises(T.NanLoss, match="at step 7.*last good checkpoint is step 5"):
        T.train(run, run.path, cfg, UI(Common(quiet=True)), resumed=False)
    assert latest_checkpoint(run.path).step == 5
    assert not (run.path / "COMPLETE").exists() and not (run.path / "lam.safetensors").exists()
    monkeypatch.setattr(T, "vq_loss", real)
    summary = T.train(
        run, run.path, cfg, UI(Common(quiet=True)), resumed=True
    )  # --resume continues from step 5
    assert summary["steps"] == 20
    steps = [m["step"] for m in run.read_metrics() if "mse" in m]
    assert steps == sorted(steps) and steps[-1] == 20
