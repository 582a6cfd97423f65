"""A word-level instruction tokenizer trained on the run's own corpus (Hugging Face ``tokenizers``), saved
in the run as ``tokenizer.json`` so that serving tokenises exactly as training did."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

PAD, UNK = "[PAD]", "[UNK]"


class InstructionTokenizer:
    def __init__(self, tok, max_len: int):
        self.tok = tok
        self.max_len = int(max_len)
        self.pad_id = int(tok.token_to_id(PAD))

    @classmethod
    def train(cls, corpus: Sequence[str], vocab_size: int, max_len: int) -> InstructionTokenizer:
        from tokenizers import Tokenizer, models, normalizers, pre_tokenizers, trainers

        tok = Tokenizer(models.WordLevel(unk_token=UNK))
        tok.normalizer = normalizers.Sequence([normalizers.NFKC(), normalizers.Lowercase()])
        tok.pre_tokenizer = pre_tokenizers.Whitespace()
        tok.train_from_iterator(list(corpus), trainers.WordLevelTrainer(vocab_size=vocab_size,
                                                                        special_tokens=[PAD, UNK]))  # fmt: skip
        return cls(tok, max_len)

    @classmethod
    def load(cls, path: Path, max_len: int) -> InstructionTokenizer:
        from tokenizers import Tokenizer

        return cls(Tokenizer.from_file(str(path)), max_len)

    def save(self, path: Path) -> None:
        self.tok.save(str(path))

    @property
    def vocab_size(self) -> int:
        return int(self.tok.get_vocab_size())

    def __call__(self, texts: Sequence[str]) -> np.ndarray:
        """(B, max_len) int64 ids, padded with PAD and cut at max_len."""
        out = np.full((len(texts), self.max_len), self.pad_id, dtype=np.int64)
        for i, enc in enumerate(self.tok.encode_batch(list(texts))):
            ids = enc.ids[: self.max_len]
            out[i, : len(ids)] = ids
        return out
