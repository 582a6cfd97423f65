"""Which samples a batch draws: balanced across stores by default, with per-store weights and fractions.

Each store's training samples come from its train-split clips; ``--fraction STORE=F`` keeps the first F of
them in a fixed order (by clip id hash, so 25 % is a subset of 50 %: the data-scaling study of paper Fig. 4).
A batch draws its store for each sample with probability proportional to the store's weight (default 1 each,
the paper's balanced sampling), then a sample uniformly within it. Draws depend only on (seed, step), and
rank r of w takes its slice of the global batch, so N processes see what one would.
"""

from __future__ import annotations

import hashlib
import math

import numpy as np

from wbvla_cli.errors import ConfigError
from wbvla_cli.vla.labels import LabelSet


def _hash(text: str) -> int:
    return int.from_bytes(hashlib.sha256(text.encode()).digest()[:8], "little")


class Sampler:
    def __init__(self, labels: LabelSet, clip_ids: list[list[str]], weights: list[float], fractions: list[float],
                 seed: int):  # fmt: skip
        self.seed = int(seed)
        self.pools: list[np.ndarray] = []
        for si, f in enumerate(fractions):
            mask = (labels.store == si) & ~labels.val
            clips = sorted(set(labels.clip[mask].tolist()), key=lambda c: _hash(clip_ids[si][c]))
            keep = set(clips[: int(math.ceil(f * len(clips)))])
            pool = np.flatnonzero(mask & np.isin(labels.clip, list(keep)))
            self.pools.append(pool)
        self.weights = np.array([w if len(p) else 0.0 for w, p in zip(weights, self.pools, strict=True)])
        if self.weights.sum() <= 0:
            raise ConfigError("no training samples: every store is empty, weighted 0 or cut to fraction 0")
        self.p = self.weights / self.weights.sum()

    def batch(self, step: int, size: int, rank: int = 0, world: int = 1) -> np.ndarray:
        """Sample indices (size // world,) of this rank's slice of the global batch at ``step``."""
        rng = np.random.default_rng([self.seed, int(step)])
        which = rng.choice(len(self.pools), size=size, p=self.p)
        idx = np.array([self.pools[s][rng.integers(len(self.pools[s]))] for s in which], dtype=np.int64)
        per = size // world
        return idx[rank * per : (rank + 1) * per]

    def sizes(self) -> list[int]:
        return [len(p) for p in self.pools]
