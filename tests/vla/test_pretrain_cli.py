"""pretrain-vla end to end: latent labels from both LAMs, cached; training through the harness; held-out
accuracy beside its baselines; the ablation variants; bad input; DDP with gloo against one process."""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pytest
import torch

from tests.conftest import assert_one_line_error, one_and_two_processes, run_cli, run_cli_here

VLA = [
    "--width",
    "32",
    "--depth",
    "1",
    "--heads",
    "2",
    "--batch-size",
    "8",
    "--val-every",
    "5",
    "--threads",
    "1",
]


@pytest.mark.slow
def test_pretrain_writes_a_model_its_labels_and_an_evaluation(lams, loco_store, mani_store, tmp_path):
    root = tmp_path / "runs"
    p = run_cli("pretrain-vla", "--lam-loco", lams["loco"], "--lam-mani", lams["mani"],
                "--data", str(loco_store), str(mani_store), "--steps", "10", *VLA,
                "--runs-root", str(root), "--json", "--quiet")  # fmt: skip
    assert p.returncode == 0, p.stderr
    out = json.loads(p.stdout)
    run = Path(out["run_dir"])
    assert out["steps"] == 10 and set(out["heads"]) == {"mani", "loco"}
    for h in ("mani", "loco"):
        r = out["heads"][h]
        assert 0 <= r["top1"] <= r["top3"] <= 1 and 0 <= r["majority"] <= 1 and r["language_only"] is not None
    for f in ("labels.h5", "tokenizer.json", "vla.json", "vla.safetensors", "language_only.safetensors",
              "eval.json", "eval.md", "curves.png", "COMPLETE"):  # fmt: skip
        assert (run / f).is_file(), f
    meta = json.loads((run / "vla.json").read_text())
    assert meta["format"] == "wbvla-vla" and meta["heads"]["loco"]["lam"] == lams["loco"]
    inputs = json.loads((run / "manifest.json").read_text())["inputs"]
    assert {i.get("role") for i in inputs} == {"data", "lam-loco", "lam-mani"}
    # the model loads without the training code's state and predicts both heads
    import torch

    from wbvla_cli.vla.train import load_vla

    model, tok, _ = load_vla(run)
    logits = model.predict(
        torch.zeros(2, 64, 64, 3, dtype=torch.uint8), torch.from_numpy(tok(["walk forward"] * 2))
    )
    assert logits["mani"].shape[:2] == (2, 4) and logits["loco"].shape[:2] == (2, 4)


def test_labels_come_from_each_lam_at_its_gap_and_are_reused(lams, loco_store, mani_store):
    from wbvla_cli.data.store import ClipStore
    from wbvla_cli.vla import labels as L
    from wbvla_cli.vla.config import PretrainVlaConfig
    from wbvla_cli.vla.stage import load_lams

    cfg = PretrainVlaConfig(lam_loco=lams["loco"], lam_mani=lams["mani"], data=(str(loco_store),), stride=3)
    got = load_lams(cfg)
    stores = [ClipStore(loco_store)]
    ls = L.compute(stores, got, L.plan(stores, got, 3))
    assert set(ls.codes) == {"mani", "loco"} and len(ls) > 0
    # each head's codes are its LAM's encoding of (o_t, o_t+k_head)
    import torch

    for lam in got:
        i = len(ls) // 2
        c, t = int(ls.clip[i]), int(ls.t[i])
        k = L.gap_frames(lam.gap_s, stores[0].clips[c].fps)
        a, b = stores[0].read_pair(c, t, k)
        want = lam.model.encode(
            lam.backbone(torch.from_numpy(a[None])), lam.backbone(torch.from_numpy(b[None]))
        )
        assert ls.codes[lam.head][i].tolist() == want[0].tolist()
    # loco clips without their own instruction get their primitive's template, with the goal
    assert any(" toward the " in s or " to the " in s for s in ls.instructions)
    ident = L.identity(stores, got, 3)
    path = Path(stores[0].path).parent / "labels-test.h5"
    L.save(path, ls, ident)
    again = L.load(path, ident)
    assert again is not None and np.array_equal(again.codes["loco"], ls.codes["loco"])
    assert L.load(path, {**ident, "stride": 4}) is None  # other labels: not reused
    path.unlink()


def test_sampling_is_balanced_weighted_and_fractional():
    from wbvla_cli.vla.data import Sampler
    from wbvla_cli.vla.labels import LabelSet

    n0, n1 = 900, 100  # store 0 has 9x the samples of store 1
    store = np.r_[np.zeros(n0), np.ones(n1)].astype(np.int16)
    clip = np.r_[np.arange(n0) // 10, np.arange(n1) // 10].astype(np.int32)
    ls = LabelSet(store=store, clip=clip, t=np.zeros(n0 + n1, np.int32), val=np.zeros(n0 + n1, bool),
                  instruction=np.zeros(n0 + n1, np.int32), instructions=["x"], codes={}, codebook={})  # fmt: skip
    ids = [[f"a{i}" for i in range(90)], [f"b{i}" for i in range(10)]]
    balanced = Sampler(ls, ids, [1.0, 1.0], [1.0, 1.0], seed=0)
    draws = np.concatenate([balanced.batch(s, 64) for s in range(50)])
    assert abs((store[draws] == 1).mean() - 0.5) < 0.06
    weighted = Sampler(ls, ids, [3.0, 1.0], [1.0, 1.0], seed=0)
    draws = np.concatenate([weighted.batch(s, 64) for s in range(50)])
    assert abs((store[draws] == 0).mean() - 0.75) < 0.06
    quarter = Sampler(ls, ids, [1.0, 1.0], [0.25, 1.0], seed=0)
    half = Sampler(ls, ids, [1.0, 1.0], [0.5, 1.0], seed=0)
    q, h = set(clip[quarter.pools[0]].tolist()), set(clip[half.pools[0]].tolist())
    assert len(q) == 23 and len(h) == 45 and q <= h  # 25 % is a subset of 50 %
    # rank slices of one global batch
    full = balanced.batch(7, 8)
    assert np.array_equal(np.r_[balanced.batch(7, 8, 0, 2), balanced.batch(7, 8, 1, 2)], full)


def test_mani_only_and_shared_variants(lams, loco_store, mani_store, tmp_path):
    from wbvla_cli.vla.config import PretrainVlaConfig

    assert PretrainVlaConfig(lam_mani="m").heads_wanted() == ("mani",)
    assert PretrainVlaConfig(lam_shared="s").heads_wanted() == ("shared",)
    p = run_cli_here("pretrain-vla", "--lam-mani", lams["mani"], "--data", str(mani_store), "--steps", "2", *VLA,
                     "--no-language-only", "--stem", "conv", "--runs-root", str(tmp_path), "--json",
                     "--quiet")  # fmt: skip
    assert p.returncode == 0, p.stderr
    out = json.loads(p.stdout)
    assert set(out["heads"]) == {"mani"} and out["heads"]["mani"]["language_only"] is None
    from wbvla_cli.vla.train import load_vla

    vla, _, meta = load_vla(out["run_dir"])  # the convolutional stem, recorded and rebuilt
    assert vla.arch.stem == "conv" and isinstance(vla.patch, torch.nn.Sequential)


def test_bad_input_is_one_line_and_leaves_no_run(lams, loco_store, mani_store, tmp_path):
    root = tmp_path / "runs"
    base = ["pretrain-vla", "--steps", "2", *VLA, "--runs-root", str(root)]
    # a LAM of the wrong kind, a run of another stage
    assert_one_line_error(
        run_cli_here(*base, "--lam-mani", lams["loco"], "--data", str(loco_store)), "kind 'loco'"
    )
    assert_one_line_error(run_cli_here(*base, "--lam-mani", str(Path(loco_store).parent), "--data", str(loco_store)),
                          "manifest")  # fmt: skip
    # shared with a per-domain LAM, no LAM at all
    assert_one_line_error(run_cli_here(*base, "--lam-shared", lams["mani"], "--lam-loco", lams["loco"],
                                       "--data", str(loco_store)), "alone")  # fmt: skip
    assert_one_line_error(run_cli_here(*base, "--data", str(loco_store)), "--lam-mani")
    # a store at a resolution the LAM cannot read
    from wbvla_cli.data.store import StoreWriter

    big = tmp_path / "big"
    StoreWriter(big, 96, 96, 0.25).ensure_val()
    assert_one_line_error(run_cli_here(*base, "--lam-mani", lams["mani"], "--data", str(big)), "96x96")
    # a weight for a store that was not given, a malformed fraction
    assert_one_line_error(run_cli_here(*base, "--lam-mani", lams["mani"], "--data", str(mani_store),
                                       "--weight", "elsewhere=2"), "no --data store")  # fmt: skip
    assert_one_line_error(run_cli_here(*base, "--lam-mani", lams["mani"], "--data", str(mani_store),
                                       "--fraction", "half"), "STORE=NUMBER")  # fmt: skip
    assert_one_line_error(run_cli_here(*base, "--lam-mani", lams["mani"], "--data", str(mani_store),
                                       "--stem", "conv", "--patch", "6"), "power of two")  # fmt: skip
    assert not root.exists() or not any(root.rglob("manifest.json"))


@pytest.mark.slow
def test_ddp_with_gloo_matches_one_process(lams, loco_store, mani_store, tmp_path):
    from safetensors.numpy import load_file

    common = ["pretrain-vla", "--lam-loco", lams["loco"], "--lam-mani", lams["mani"], "--data", str(loco_store),
              str(mani_store), "--steps", "4", *VLA, "--no-language-only", "--json", "--quiet"]  # fmt: skip
    a, b = one_and_two_processes(common, tmp_path, 29531)
    assert a["world_size"] == 1 and b["world_size"] == 2
    wa = load_file(os.path.join(a["run_dir"], "vla.safetensors"))
    wb = load_file(os.path.join(b["run_dir"], "vla.safetensors"))
    for k in wa:
        np.testing.assert_allclose(wa[k], wb[k], atol=2e-4, rtol=1e-3, err_msg=k)


def test_nan_stop_then_resume_reuses_the_labels(lams, mani_store, tmp_path, monkeypatch):
    import torch

    from wbvla_cli.vla import train as T

    real, calls = T.ce_loss, {"n": 0}

    def poisoned(logits, codes):
        calls["n"] += 1
        loss = real(logits, codes)
        return loss * torch.tensor(float("nan")) if calls["n"] == 5 else loss  # step 4 (one model, no twin)

    monkeypatch.setattr(T, "ce_loss", poisoned)
    args = ["pretrain-vla", "--lam-mani", lams["mani"], "--data", str(mani_store), "--steps", "8", *VLA,
            "--no-language-only", "--checkpoint-every", "2", "--runs-root", str(tmp_path), "--quiet"]  # fmt: skip
    p = run_cli_here(*args)
    assert_one_line_error(p, "step 4", "last good checkpoint is step 4")
    (run,) = (tmp_path / "pretrain-vla").iterdir()
    labels = run / "labels.h5"
    assert labels.is_file() and not (run / "COMPLETE").exists()
    stamp = labels.stat().st_mtime_ns
    monkeypatch.setattr(T, "ce_loss", real)
    p = run_cli_here("pretrain-vla", "--resume", str(run), "--json", "--quiet")
    assert p.returncode == 0, p.stderr
    assert json.loads(p.stdout)["steps"] == 8 and labels.stat().st_mtime_ns == stamp  # labels reused
    steps = [
        m["step"]
        for m in map(json.loads, (run / "metrics.jsonl").read_text().splitlines())
        if "loss_vla" in m
    ]
    assert steps == sorted(steps) and steps[-1] == 8
