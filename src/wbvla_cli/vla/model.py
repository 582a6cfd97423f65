"""The default VLA, trained from scratch on CPUs: head RGB and instruction in, latent action codes out.

Tokens, in one pre-norm transformer trunk (width D)::

    [ image patches (N) | instruction tokens (L) | latent queries: c_mani (T_m), c_loco (T_l) ]

Image patches come from a strided convolution (a ViT patch embedding) of the standardised frame, or with
``stem="conv"`` from a stack of 3x3 stride-2 convolutions to the same grid (Xiao et al., "Early convolutions
help transformers see better", NeurIPS 2021: a convolutional stem in place of the patchify layer makes a ViT
trained from scratch on little data more accurate and its optimisation steadier); instruction
tokens from an embedding of the word-level ids; each latent query is a learned vector per code position.
Every position has a learned position embedding and a type embedding (image, text, query). Padding tokens are
masked out of attention. A linear head per action reads its queries and gives logits over its LAM's codebook.

Decoding (``decoding``): ``joint`` predicts every code position at once (queries see each other, no code is
fed back); ``autoregressive`` feeds the embedding of the previous position's code into each query (teacher
forcing in training, greedy at inference) and masks later queries, as UniVLA decodes its ACT tokens in order.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import torch
import torch.nn.functional as F
from torch import nn

from wbvla_cli.vla.config import check_stem

IMAGE, TEXT, QUERY = 0, 1, 2


@dataclass(frozen=True)
class VlaArch:
    image_size: int
    patch: int
    width: int
    depth: int
    heads: int
    vocab: int
    max_text: int
    pad_id: int
    head_tokens: tuple[tuple[str, int, int], ...]  # (head name, code positions, codebook size)
    decoding: str = "joint"
    stem: str = "patch"  # patch: one strided convolution | conv: log2(patch) 3x3 stride-2 convolutions

    def to_json(self) -> dict:
        return asdict(self)

    @classmethod
    def from_json(cls, d: dict) -> VlaArch:
        return cls(**{**d, "head_tokens": tuple(tuple(h) for h in d["head_tokens"])})


def image_stem(kind: str, patch: int, width: int) -> nn.Module:
    """(B, 3, H, W) -> (B, width, H / patch, W / patch): a ViT patch embedding, or a convolutional stem of
    log2(patch) 3x3 stride-2 convolutions (channels doubling to ``width``, GroupNorm, GELU) and a 1x1
    projection. GroupNorm rather than BatchNorm: the same function in training and at a 10 Hz tick of one image."""
    if kind == "patch":
        return nn.Conv2d(3, width, patch, patch)
    check_stem(kind, patch)
    n = patch.bit_length() - 1
    layers: list[nn.Module] = []
    c_in = 3
    for i in range(n):
        c = max(8, width >> (n - 1 - i))
        layers += [nn.Conv2d(c_in, c, 3, 2, 1, bias=False), nn.GroupNorm(math.gcd(c, 8), c), nn.GELU()]
        c_in = c
    layers.append(nn.Conv2d(c_in, width, 1))
    return nn.Sequential(*layers)


class LatentVLA(nn.Module):
    mean: torch.Tensor  # buffers: ImageNet statistics in pixel units
    std: torch.Tensor
    kinds: torch.Tensor

    def __init__(self, arch: VlaArch):
        super().__init__()
        self.arch = arch
        D = arch.width
        self.grid = arch.image_size // arch.patch
        n_img = self.grid * self.grid
        self.n_query = sum(t for _, t, _ in arch.head_tokens)
        self.patch = image_stem(arch.stem, arch.patch, D)
        self.text = nn.Embedding(arch.vocab, D)
        self.query = nn.Parameter(torch.randn(1, self.n_query, D) * 0.02)
        self.pos = nn.Parameter(torch.randn(1, n_img + arch.max_text + self.n_query, D) * 0.02)
        self.kind_embed = nn.Embedding(3, D)
        kinds = [IMAGE] * n_img + [TEXT] * arch.max_text + [QUERY] * self.n_query
        self.register_buffer("kinds", torch.tensor(kinds), persistent=False)
        if arch.decoding == "autoregressive":
            self.code_embed = nn.ModuleDict({h: nn.Embedding(k, D) for h, _, k in arch.head_tokens})
        layer = nn.TransformerEncoderLayer(D, arch.heads, 4 * D, dropout=0.0, activation="gelu",
                                           batch_first=True, norm_first=True)  # fmt: skip
        self.trunk = nn.TransformerEncoder(layer, arch.depth, enable_nested_tensor=False)
        self.norm = nn.LayerNorm(D)
        self.out = nn.ModuleDict({h: nn.Linear(D, k) for h, _, k in arch.head_tokens})
        self.register_buffer(
            "mean", torch.tensor([0.485, 0.456, 0.406]).view(1, 3, 1, 1) * 255, persistent=False
        )
        self.register_buffer(
            "std", torch.tensor([0.229, 0.224, 0.225]).view(1, 3, 1, 1) * 255, persistent=False
        )

    def _queries(self, b: int, codes: dict[str, torch.Tensor] | None) -> torch.Tensor:
        q = self.query.expand(b, -1, -1)
        if self.arch.decoding != "autoregressive" or codes is None:
            return q
        prev = []  # each query gets the previous position's code (the first of a head gets none)
        for h, _t, _ in self.arch.head_tokens:
            e = self.code_embed[h](codes[h].long())  # (B, t, D)
            prev.append(torch.cat([torch.zeros_like(e[:, :1]), e[:, :-1]], 1))
        return q + torch.cat(prev, 1)

    def _mask(self, pad: torch.Tensor) -> tuple[torch.Tensor | None, torch.Tensor]:
        """Key padding mask (B, S), and for autoregressive decoding a causal mask among the queries."""
        n_img = self.grid * self.grid
        b = pad.shape[0]
        key_pad = torch.cat([torch.zeros(b, n_img, dtype=torch.bool, device=pad.device), pad,
                             torch.zeros(b, self.n_query, dtype=torch.bool, device=pad.device)], 1)  # fmt: skip
        if self.arch.decoding != "autoregressive":
            return None, key_pad
        S = key_pad.shape[1]
        m = torch.zeros(S, S, dtype=torch.bool, device=pad.device)
        start = 0
        q0 = S - self.n_query
        for _, t, _ in self.arch.head_tokens:  # within a head, query i does not see queries after it
            blk = torch.triu(torch.ones(t, t, dtype=torch.bool, device=pad.device), 1)
            m[q0 + start : q0 + start + t, q0 + start : q0 + start + t] = blk
            start += t
        m[:q0, q0:] = True  # image and text tokens do not read the queries
        return m, key_pad

    def forward(self, images: torch.Tensor, text: torch.Tensor, codes: dict[str, torch.Tensor] | None = None,
                blank_image: bool = False) -> dict[str, torch.Tensor]:  # fmt: skip
        """images (B, H, W, 3) uint8, text (B, L) ids -> {head: logits (B, T_head, K_head)}.

        ``codes`` (teacher forcing) matters only for autoregressive decoding; ``blank_image`` zeroes the
        image tokens' content (the language-only baseline)."""
        return self.code_logits(self.hidden(images, text, codes, blank_image))

    def code_logits(self, h: torch.Tensor) -> dict[str, torch.Tensor]:
        """{head: logits (B, T_head, K_head)} from the trunk's final states (what :meth:`hidden` returns)."""
        q = h[:, -self.n_query :]
        out, start = {}, 0
        for name, t, _ in self.arch.head_tokens:
            out[name] = self.out[name](q[:, start : start + t])
            start += t
        return out

    def decoder_states(self, h: torch.Tensor) -> torch.Tensor:
        """The image-patch and latent-query states (B, N_image + N_query, D) of the trunk's final states."""
        return torch.cat([h[:, : self.grid * self.grid], h[:, -self.n_query :]], 1)

    def hidden(self, images: torch.Tensor, text: torch.Tensor, codes: dict[str, torch.Tensor] | None = None,
               blank_image: bool = False) -> torch.Tensor:  # fmt: skip
        """The trunk's final states (B, N_image + L + N_query, D): image patches, instruction, latent queries."""
        b = images.shape[0]
        x = images.permute(0, 3, 1, 2).float()
        x = (x - self.mean) / self.std
        img = self.patch(x).flatten(2).transpose(1, 2)  # (B, N, D)
        if blank_image:
            img = torch.zeros_like(img)
        tok = self.text(text)  # (B, L, D)
        h = torch.cat([img, tok, self._queries(b, codes)], 1) + self.pos + self.kind_embed(self.kinds)
        attn, key_pad = self._mask(text == self.arch.pad_id)
        return self.norm(self.trunk(h, mask=attn, src_key_padding_mask=key_pad))

    def action_states(self, images: torch.Tensor, text: torch.Tensor) -> torch.Tensor:
        """What an action decoder reads: the image-patch and latent-query states (B, N_image + N_query, D),
        the queries after greedy decoding of the codes when decoding is autoregressive."""
        codes = None
        if self.arch.decoding == "autoregressive":
            with torch.no_grad():
                codes = {h: lg.argmax(-1) for h, lg in self.predict(images, text).items()}
        return self.decoder_states(self.hidden(images, text, codes))

    @torch.no_grad()
    def predict(
        self, images: torch.Tensor, text: torch.Tensor, blank_image: bool = False
    ) -> dict[str, torch.Tensor]:
        """Logits per head; autoregressive decoding feeds back its own greedy codes position by position."""
        if self.arch.decoding != "autoregressive":
            return self(images, text, blank_image=blank_image)
        codes = {h: torch.zeros(images.shape[0], t, dtype=torch.long, device=images.device)
                 for h, t, _ in self.arch.head_tokens}  # fmt: skip
        out = {}
        for i in range(max(t for _, t, _ in self.arch.head_tokens)):
            out = self(images, text, codes, blank_image)
            for h, t, _ in self.arch.head_tokens:
                if i < t:
                    codes[h][:, i] = out[h][:, i].argmax(-1)
        return out


def ce_loss(logits: dict[str, torch.Tensor], codes: dict[str, torch.Tensor]) -> torch.Tensor:
    """Cross-entropy of the codes under the logits, summed over heads, mean over positions: -log pi(c | o, l)."""
    return sum(
        F.cross_entropy(lg.flatten(0, 1).float(), codes[h].flatten().long()) for h, lg in logits.items()
    )  # type: ignore[return-value]
