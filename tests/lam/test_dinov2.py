"""The dinov2 backbone on a tiny randomly initialised DINOv2 saved in Hugging Face format (no download)."""

from __future__ import annotations

import json

import pytest

from tests.conftest import TINY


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


@pytest.mark.slow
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


HUBCONF = '''
import torch
from torch import nn


class _TinyDino(nn.Module):
    """The hub model's contract: patch_size, embed_dim, forward_features -> x_norm_patchtokens."""

    def __init__(self):
        super().__init__()
        self.patch_size = 14
        self.embed_dim = 20
        self.proj = nn.Conv2d(3, 20, 14, 14)
        self.norm = nn.LayerNorm(20)

    def forward_features(self, x):
        t = self.proj(x).flatten(2).transpose(1, 2)
        return {"x_norm_patchtokens": self.norm(t), "x_norm_clstoken": t.mean(1)}


def dinov2_vits14(pretrained=True, **kw):
    assert not pretrained, "wbvla must not ask the hub for weights"
    return _TinyDino()
'''


def test_torch_hub_checkout_is_read_with_its_local_weights(tmp_path):
    import importlib.util

    import torch

    from wbvla_cli.errors import ConfigError
    from wbvla_cli.lam.backbones import Dinov2Backbone

    d = tmp_path / "dinov2_checkout"
    d.mkdir()
    (d / "hubconf.py").write_text(HUBCONF)
    with pytest.raises(ConfigError, match="needs its .pth weights"):
        Dinov2Backbone(d, 56)
    spec = importlib.util.spec_from_file_location("hubconf_test", d / "hubconf.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    ref = mod.dinov2_vits14(pretrained=False)
    torch.save(ref.state_dict(), d / "dinov2_vits14_pretrain.pth")
    bb = Dinov2Backbone(d, 64)
    assert (bb.side, bb.num_tokens, bb.token_dim) == (56, 16, 20)
    frames = torch.randint(0, 255, (2, 64, 64, 3), dtype=torch.uint8)
    x = frames.float().div(255).permute(0, 3, 1, 2)
    x = torch.nn.functional.interpolate(
        x, size=(56, 56), mode="bilinear", align_corners=False, antialias=True
    )
    x = (x - bb.mean) / bb.std
    torch.testing.assert_close(bb(frames), ref.forward_features(x)["x_norm_patchtokens"])  # the saved weights
