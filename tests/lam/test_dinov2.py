"""The dinov2 backbone on a tiny randomly initialised DINOv2 saved in Hugging Face format (no download)."""

from __future__ import annotations

import json

import pytest

from tests.lam.conftest import TINY


@pytest.fixture(scope="module")
def tiny_dino(tmp_path_factory):
    transformers = pytest.importorskip("transformers", reason="the dinov2 extra: pip install 'wbvla[dinov2]'")
    d = tmp_path_factory.mktemp("dinov2")
    cfg = transformers.Dinov2Config(
        hidden_size=24,
        num_hidden_layers=1,
        num_attention_heads=2,
        intermediate_size=48,
        patch_size=14,
        image_size=56,
    )
    transformers.Dinov2Model(cfg).save_pretrained(d)
    return d


def test_features_are_the_decoder_target(tiny_dino):
    import torch

    from wbvla_cli.lam.backbones import Dinov2Backbone

    bb = Dinov2Backbone(tiny_dino, 64)
    assert (bb.side, bb.num_tokens, bb.token_dim) == (56, 16, 24)
    tok = bb(torch.randint(0, 255, (3, 64, 64, 3), dtype=torch.uint8))
    assert tok.shape == (3, 16, 24) and torch.isfinite(tok).all()
    assert not any(p.requires_grad for p in bb.parameters())  # frozen


def test_train_and_rrg_with_dinov2(cli, tiny_dino, loco_store, tmp_path):
    proc = cli(
        "train-lam",
        "--kind",
        "loco",
        "--data",
        str(loco_store),
        "--backbone",
        "dinov2",
        "--backbone-path",
        str(tiny_dino),
        "--steps",
        "3",
        *TINY,
        "--runs-root",
        str(tmp_path),
        "--json",
    )
    assert proc.returncode == 0, proc.stderr
    run = json.loads(proc.stdout)["run_dir"]
    meta = json.loads((tmp_path / "train-lam" / run.rsplit("/", 1)[1] / "lam.json").read_text())
    assert meta["backbone"] == "dinov2" and meta["arch"]["token_dim"] == 24
    proc = cli("rrg", "--lam", run, "--data", str(loco_store), "--runs-root", str(tmp_path), "--json")
    assert proc.returncode == 0, proc.stderr
    assert "loco" in json.loads(proc.stdout)["lams"]
