"""The latent action model: a VQ-VAE over frame pairs (paper, Section 3.1 and Appendix A.1).

Shapes (B batch, N tokens per frame, P token size, L latent tokens, D width, C code dim)::

    tokens(o_t), tokens(o_{t+k})           (B, N, P)   backbone output (pixel patches or DINOv2 features)
    encoder: spatio-temporal blocks         (B, 2, N, D)  spatial attention within a frame, temporal across the two
             L learned action queries       (B, L, D)   cross-attend to the encoded tokens
             -> z                           (B, L, C)
    quantiser: nearest codebook entry       (B, L) codes, (B, L, C) quantised (straight-through)
    decoder: tokens(o_t) + projected codes  (B, N + L, D)  full self-attention
             -> o_{t+k} tokens              (B, N, P) = tokens(o_t) + predicted change

The decoder predicts the change from o_t, so that an untrained model starts near the copy-last-frame
baseline and RRG measures what the codes add. Loss (``vq_loss``): MSE + w_cb ||sg[z] - c||^2 +
w_commit ||z - sg[c]||^2. The original VQ-VAE (and UniVLA) put beta = 0.25 on the commitment term; the
paper's formula writes beta on the codebook term. Both weights are options; the default is the standard form.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn


@dataclass(frozen=True)
class LamArch:
    token_dim: int  # P
    num_tokens: int  # N
    width: int = 192
    depth: int = 3  # spatio-temporal encoder blocks
    decoder_depth: int = 3
    heads: int = 4
    latent_tokens: int = 4
    codebook_size: int = 16
    code_dim: int = 32
    mlp_ratio: float = 4.0


class Block(nn.Module):
    def __init__(self, dim: int, heads: int, mlp_ratio: float):
        super().__init__()
        self.n1 = nn.LayerNorm(dim)
        self.attn = nn.MultiheadAttention(dim, heads, batch_first=True)
        self.n2 = nn.LayerNorm(dim)
        hidden = int(dim * mlp_ratio)
        self.mlp = nn.Sequential(nn.Linear(dim, hidden), nn.GELU(), nn.Linear(hidden, dim))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        h = self.n1(x)
        x = x + self.attn(h, h, h, need_weights=False)[0]
        return x + self.mlp(self.n2(x))


class STBlock(nn.Module):
    """Spatial attention within each frame, then temporal attention across frames at each position."""

    def __init__(self, dim: int, heads: int, mlp_ratio: float):
        super().__init__()
        self.spatial = Block(dim, heads, mlp_ratio)
        self.temporal = Block(dim, heads, mlp_ratio)

    def forward(self, x: torch.Tensor) -> torch.Tensor:  # (B, T, N, D)
        b, t, n, d = x.shape
        x = self.spatial(x.reshape(b * t, n, d)).reshape(b, t, n, d)
        x = x.transpose(1, 2).reshape(b * n, t, d)
        x = self.temporal(x).reshape(b, n, t, d).transpose(1, 2)
        return x


class CrossBlock(nn.Module):
    def __init__(self, dim: int, heads: int, mlp_ratio: float):
        super().__init__()
        self.nq = nn.LayerNorm(dim)
        self.nk = nn.LayerNorm(dim)
        self.attn = nn.MultiheadAttention(dim, heads, batch_first=True)
        self.n2 = nn.LayerNorm(dim)
        hidden = int(dim * mlp_ratio)
        self.mlp = nn.Sequential(nn.Linear(dim, hidden), nn.GELU(), nn.Linear(hidden, dim))

    def forward(self, q: torch.Tensor, kv: torch.Tensor) -> torch.Tensor:
        # no residual from the queries: they are shared by every sample, and a latent dominated by them
        # points the same way for every pair and collapses the codebook onto one entry
        k = self.nk(kv)
        h = self.attn(self.nq(q), k, k, need_weights=False)[0]
        return h + self.mlp(self.n2(h))


class VectorQuantizer(nn.Module):
    """Nearest-entry quantisation with usage tracking (for perplexity and dead-code restarts).

    The model hands it l2-normalised latents (codes compared by direction, as in ViT-VQGAN): with
    the small codebooks of LAMs, unnormalised latents collapsed onto one entry on our data.
    """

    usage: torch.Tensor  # (size,) a buffer

    def __init__(self, size: int, dim: int):
        super().__init__()
        self.codebook = nn.Parameter(torch.randn(size, dim) / math.sqrt(dim))
        self.register_buffer("usage", torch.zeros(size))  # codes chosen since the last restart check

    def forward(self, z: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        flat = z.reshape(-1, z.shape[-1])
        d = (
            flat.pow(2).sum(1, keepdim=True)
            - 2 * flat @ self.codebook.t()
            + self.codebook.pow(2).sum(1)[None]
        )
        idx = d.argmin(1)
        q = self.codebook[idx].view_as(z)
        return q, idx.view(z.shape[:-1])


class LatentActionModel(nn.Module):
    def __init__(self, arch: LamArch):
        super().__init__()
        self.arch = arch
        D = arch.width
        self.embed = nn.Linear(arch.token_dim, D)
        self.pos = nn.Parameter(torch.zeros(1, 1, arch.num_tokens, D))
        self.time = nn.Parameter(torch.zeros(1, 2, 1, D))
        self.encoder = nn.ModuleList(STBlock(D, arch.heads, arch.mlp_ratio) for _ in range(arch.depth))
        self.queries = nn.Parameter(torch.randn(1, arch.latent_tokens, D) * 0.02)
        self.pool = CrossBlock(D, arch.heads, arch.mlp_ratio)
        self.to_z = nn.Sequential(nn.LayerNorm(D), nn.Linear(D, arch.code_dim, bias=False))
        self.vq: VectorQuantizer = VectorQuantizer(arch.codebook_size, arch.code_dim)
        self.dec_embed = nn.Linear(arch.token_dim, D)
        self.dec_pos = nn.Parameter(torch.zeros(1, arch.num_tokens, D))
        self.from_code = nn.Linear(arch.code_dim, D)
        self.code_pos = nn.Parameter(torch.zeros(1, arch.latent_tokens, D))
        self.decoder = nn.ModuleList(Block(D, arch.heads, arch.mlp_ratio) for _ in range(arch.decoder_depth))
        self.out_norm = nn.LayerNorm(D)
        self.head = nn.Linear(D, arch.token_dim)
        nn.init.trunc_normal_(self.pos, std=0.02)
        nn.init.trunc_normal_(self.dec_pos, std=0.02)
        nn.init.trunc_normal_(self.time, std=0.02)
        nn.init.trunc_normal_(self.code_pos, std=0.02)
        # start near the copy-last-frame prediction; a zero head would cut the reconstruction gradient to
        # the codes at the start, and the VQ terms alone collapse every latent onto one entry
        nn.init.normal_(self.head.weight, std=1e-3)
        nn.init.zeros_(self.head.bias)

    def encode_continuous(self, x_t: torch.Tensor, x_tk: torch.Tensor) -> torch.Tensor:
        x = torch.stack([x_t, x_tk], dim=1)  # (B, 2, N, P)
        h = self.embed(x) + self.pos + self.time
        for blk in self.encoder:
            h = blk(h)
        b = h.shape[0]
        # the queries read the change between the two encoded frames (plus the later frame), so that the
        # latent is about the pair's difference rather than what every frame of a room has in common
        kv = torch.cat([h[:, 1] - h[:, 0], h[:, 1]], dim=1)
        q = self.pool(self.queries.expand(b, -1, -1), kv)
        return self.to_z(q)  # (B, L, C)

    def decode_latent(self, x_t: torch.Tensor, q: torch.Tensor) -> torch.Tensor:
        h = torch.cat([self.from_code(q) + self.code_pos, self.dec_embed(x_t) + self.dec_pos], dim=1)
        for blk in self.decoder:
            h = blk(h)
        L = q.shape[1]
        return x_t + self.head(self.out_norm(h[:, L:]))

    def forward(self, x_t: torch.Tensor, x_tk: torch.Tensor) -> dict[str, torch.Tensor]:
        z = F.normalize(self.encode_continuous(x_t, x_tk), dim=-1)  # unit latents (see VectorQuantizer)
        q, codes = self.vq(z)
        q_st = z + (q - z).detach()  # straight-through
        pred = self.decode_latent(x_t, q_st)
        return {"z": z, "q": q, "codes": codes, "pred": pred}

    @torch.no_grad()
    def encode(self, x_t: torch.Tensor, x_tk: torch.Tensor) -> torch.Tensor:
        """Codes (B, L) of the latent action between two frames' tokens."""
        return self.vq(F.normalize(self.encode_continuous(x_t, x_tk), dim=-1))[1]

    @torch.no_grad()
    def decode(self, x_t: torch.Tensor, codes: torch.Tensor) -> torch.Tensor:
        """The later frame's tokens predicted from o_t's tokens and codes (B, L)."""
        return self.decode_latent(x_t, self.vq.codebook[codes])


def vq_loss(
    out: dict[str, torch.Tensor],
    target: torch.Tensor,
    codebook_weight: float = 1.0,
    commitment_weight: float = 0.25,
) -> dict[str, torch.Tensor]:
    mse = F.mse_loss(out["pred"], target)
    codebook = F.mse_loss(out["q"], out["z"].detach())
    commit = F.mse_loss(out["z"], out["q"].detach())
    return {
        "loss": mse + codebook_weight * codebook + commitment_weight * commit,
        "mse": mse,
        "codebook": codebook,
        "commit": commit,
    }


def code_stats(codes: torch.Tensor, size: int) -> tuple[float, float]:
    """(perplexity, share of codes used) of a batch of codes."""
    counts = torch.bincount(codes.reshape(-1), minlength=size).float()
    p = counts / counts.sum().clamp(min=1)
    ent = -(p[p > 0] * p[p > 0].log()).sum()
    return float(ent.exp()), float((counts > 0).float().mean())
