from __future__ import annotations

import torch

from wbvla_cli.lam.backbones import PatchBackbone
from wbvla_cli.lam.model import LamArch, LatentActionModel, code_stats, vq_loss


def _model(**kw):
    bb = PatchBackbone(32, 8)
    return bb, LatentActionModel(
        LamArch(
            bb.token_dim,
            bb.num_tokens,
            width=32,
            depth=1,
            decoder_depth=1,
            heads=2,
            latent_tokens=3,
            codebook_size=8,
            code_dim=6,
            **kw,
        )
    )


def test_shapes_and_copy_baseline_at_init():
    bb, m = _model()
    f = torch.randint(0, 255, (2, 4, 32, 32, 3), dtype=torch.uint8)
    x_t, x_tk = bb(f[0]), bb(f[1])
    assert x_t.shape == (4, 16, 192)
    out = m(x_t, x_tk)
    assert out["codes"].shape == (4, 3) and out["z"].shape == (4, 3, 6)
    # the head starts near zero: the untrained model predicts about "no change" (the copy baseline)
    assert (out["pred"] - x_t).abs().max() < 0.05 * x_t.abs().max()
    torch.testing.assert_close(bb.unpatch(x_t), f[0].float() / 255)
    assert m.encode(x_t, x_tk).shape == (4, 3) and m.decode(x_t, out["codes"]).shape == x_t.shape


def test_quantiser_picks_the_nearest_entry():
    _, m = _model()
    z = m.vq.codebook[torch.tensor([[2, 5, 7]])] + 1e-3
    q, idx = m.vq(z)
    assert idx.tolist() == [[2, 5, 7]]
    torch.testing.assert_close(q, m.vq.codebook[idx])


def test_the_two_vq_terms_train_different_things():
    bb, m = _model()
    f = torch.randint(0, 255, (2, 4, 32, 32, 3), dtype=torch.uint8)
    x_t, x_tk = bb(f[0]), bb(f[1])
    out = m(x_t, x_tk)
    vq_loss(out, x_tk, codebook_weight=1.0, commitment_weight=0.0)["codebook"].backward()
    assert m.vq.codebook.grad is not None and m.vq.codebook.grad.abs().sum() > 0
    assert m.to_z[1].weight.grad is None  # ||sg[z] - c||^2 moves only the codebook
    m.zero_grad(set_to_none=True)
    out = m(x_t, x_tk)
    vq_loss(out, x_tk)["commit"].backward()
    assert m.vq.codebook.grad is None and m.to_z[1].weight.grad.abs().sum() > 0


def test_code_stats():
    ppl, used = code_stats(torch.tensor([0, 0, 1, 1]), 4)
    assert abs(ppl - 2.0) < 1e-6 and used == 0.5
