"""A Hugging Face vision-language model, read from a local directory, as the VLA's backbone (``--backbone hf``).

The UniVLA recipe: every code of every head becomes a new token of the model's vocabulary (``<MANI_3>``,
``<LOCO_11>``, ``<SHARED_0>``), the input embeddings and the language-model head grow to match, and the model
learns to continue the prompt ::

    <image tokens> What action should the robot take to {instruction}?

with the latent codes, c_mani's positions first, then c_loco's: next-token cross-entropy on the code positions,
each position's logits restricted to its own head's tokens. Decoding is therefore autoregressive (greedy,
one position at a time, restricted to the head's tokens).

Nothing is ever downloaded: the directory is read with ``local_files_only=True``. The supported family (what the
directory's ``config.json`` says in ``model_type``) is PaliGemma, the one tested here on a tiny random model; other
families are refused by name until they are tested too (SmolVLM's processor wants a video processor, which needs
torchvision). The directory must hold the processor too (tokenizer and image processor), as ``save_pretrained``
writes it.

The trained backbone is saved in the run as ``hf/`` (``save_pretrained`` of model and processor, the added tokens
included), so it loads again without this module's training state.
"""

from __future__ import annotations

import json
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from wbvla_cli.errors import ConfigError

PROMPT = "What action should the robot take to {instruction}?"
FAMILIES = {"paligemma": "PaliGemma"}
PROCESSOR_FILES = ("processor_config.json", "preprocessor_config.json")


def code_token(head: str, code: int) -> str:
    return f"<{head.upper()}_{code}>"


def inspect(path: str | os.PathLike[str]) -> str:
    """The model family of a local VLM directory; anything else is a one-line ConfigError.

    Reads ``config.json`` by hand (fast, no ``transformers`` import) so that a wrong directory is refused before
    any run directory exists."""
    p = Path(path)
    where = f"--backbone-path {path}"
    if not p.is_dir():
        raise ConfigError(f"{where}: no such directory")
    cfg_file = p / "config.json"
    if not cfg_file.is_file():
        raise ConfigError(f"{where}: no config.json (not a Hugging Face model directory)")
    try:
        cfg = json.loads(cfg_file.read_text())
    except (OSError, ValueError) as e:
        raise ConfigError(f"{where}: config.json cannot be read ({e})") from None
    kind = str(cfg.get("model_type", ""))
    if kind not in FAMILIES or "vision_config" not in cfg:
        raise ConfigError(f"{where} holds a {kind or 'untyped'!r} model, not a vision-language model wbvla can "
                          f"train (model_type {' or '.join(FAMILIES)})")  # fmt: skip
    if not any((p / f).is_file() for f in PROCESSOR_FILES):
        raise ConfigError(f"{where}: no processor (processor_config.json or preprocessor_config.json); save the "
                          "processor beside the model")  # fmt: skip
    if not any(p.glob("*.safetensors")):
        raise ConfigError(f"{where}: no .safetensors weights")
    return kind


class HfPrompter:
    """Instructions -> prompt ids (the image tokens expanded by the processor), left-padded with -1."""

    def __init__(self, processor: Any, image_size: int):
        self.processor = processor
        self.image_size = int(image_size)

    def __call__(self, texts: Sequence[str]) -> np.ndarray:
        proc = self.processor
        blank = [np.zeros((self.image_size, self.image_size, 3), np.uint8)]
        prompts = [str(getattr(proc, "image_token", "")) + PROMPT.format(instruction=t) for t in texts]
        rows = [proc(text=[p], images=[blank], return_tensors="np")["input_ids"][0] for p in prompts]
        out = np.full((len(rows), max(len(r) for r in rows)), -1, dtype=np.int64)
        for i, r in enumerate(rows):
            out[i, out.shape[1] - len(r) :] = r
        return out


class HfVLA(nn.Module):
    """A local VLM that continues the prompt with latent-code tokens; the interface of :class:`LatentVLA`."""

    def __init__(self, path: str | os.PathLike[str], head_tokens: tuple[tuple[str, int, int], ...],
                 image_size: int, add_tokens: bool = True):  # fmt: skip
        super().__init__()
        from transformers import AutoModelForImageTextToText, AutoProcessor
        from transformers.utils import logging as hf_logging

        hf_logging.set_verbosity_error()
        hf_logging.disable_progress_bar()
        self.kind = inspect(path)
        self.head_tokens = tuple(head_tokens)
        self.processor = AutoProcessor.from_pretrained(str(path), local_files_only=True)
        self.model = AutoModelForImageTextToText.from_pretrained(str(path), local_files_only=True,
                                                                 dtype=torch.float32)  # fmt: skip
        tok = self.processor.tokenizer
        if add_tokens:
            new = [code_token(h, k) for h, _, n in self.head_tokens for k in range(n)]
            tok.add_tokens(new, special_tokens=True)
            self.model.resize_token_embeddings(len(tok))
        self.pad_id = int(tok.pad_token_id if tok.pad_token_id is not None else 0)
        ids = {
            h: tok.convert_tokens_to_ids([code_token(h, k) for k in range(n)]) for h, _, n in self.head_tokens
        }
        for h, v in ids.items():
            if tok.unk_token_id is not None and tok.unk_token_id in v:
                raise ConfigError(f"the backbone's tokenizer has no {h} code tokens (not a wbvla hf VLA)")
            self.register_buffer(f"codes_{h}", torch.tensor(v), persistent=False)
        self.prompter = HfPrompter(self.processor, image_size)

    def code_ids(self, head: str) -> torch.Tensor:
        return getattr(self, f"codes_{head}")

    def _pixels(self, images: torch.Tensor, blank: bool) -> dict[str, torch.Tensor]:
        ip = self.processor.image_processor
        arr = images.cpu().numpy()
        got = ip(images=list(arr), return_tensors="pt")
        out = {"pixel_values": got["pixel_values"].to(images.device)}
        if blank:
            out["pixel_values"] = torch.zeros_like(out["pixel_values"])
        return out

    def _code_seq(self, codes: dict[str, torch.Tensor]) -> torch.Tensor:
        return torch.cat([self.code_ids(h)[codes[h].long()] for h, _, _ in self.head_tokens], 1)

    def forward(self, images: torch.Tensor, text: torch.Tensor, codes: dict[str, torch.Tensor] | None = None,
                blank_image: bool = False) -> dict[str, torch.Tensor]:  # fmt: skip
        """images (B, H, W, 3) uint8, text (B, L) prompt ids (-1 = padding) -> {head: logits (B, T_h, K_h)}.

        With ``codes`` (teacher forcing) every position is scored in one pass; without, only the positions
        whose previous codes are known are meaningful (``predict`` decodes them one by one)."""
        n = sum(t for _, t, _ in self.head_tokens)
        b = images.shape[0]
        seq = (self._code_seq(codes) if codes is not None
               else torch.full((b, n), int(self.code_ids(self.head_tokens[0][0])[0]), device=text.device))  # fmt: skip
        return self._score(images, text, seq, blank_image)

    def _score(self, images: torch.Tensor, text: torch.Tensor, seq: torch.Tensor, blank: bool):
        n = seq.shape[1]
        mask = text >= 0
        ids = torch.cat([torch.where(mask, text, torch.full_like(text, self.pad_id)), seq[:, :-1]], 1)
        attn = torch.cat([mask, torch.ones_like(seq[:, :-1], dtype=torch.bool)], 1).long()
        out = self.model(input_ids=ids, attention_mask=attn, **self._pixels(images, blank))
        logits = out.logits[:, text.shape[1] - 1 : text.shape[1] - 1 + n]  # each predicts the next token
        res, start = {}, 0
        for h, t, _ in self.head_tokens:
            res[h] = logits[:, start : start + t][..., self.code_ids(h)]
            start += t
        return res

    @torch.no_grad()
    def predict(
        self, images: torch.Tensor, text: torch.Tensor, blank_image: bool = False
    ) -> dict[str, torch.Tensor]:
        """Greedy decoding, one code position at a time, each restricted to its head's tokens."""
        n = sum(t for _, t, _ in self.head_tokens)
        seq = torch.zeros(images.shape[0], n, dtype=torch.long, device=text.device)
        spans = [(h, i) for h, t, _ in self.head_tokens for i in range(t)]
        seq[:] = self.code_ids(spans[0][0])[0]
        out: dict[str, torch.Tensor] = {}
        for j, (h, i) in enumerate(spans):
            out = self._score(images, text, seq, blank_image)
            seq[:, j] = self.code_ids(h)[out[h][:, i].argmax(-1)]
        return out

    def save(self, path: Path) -> None:
        self.model.save_pretrained(str(path))
        self.processor.save_pretrained(str(path))
