"""Batches of frame pairs from clip stores, reproducible across process counts.

The global batch of step s is drawn from ``(seed, s)`` alone; under DDP each rank reads its slice of it,
so N processes see exactly the pairs one process would (tests compare the trained weights). ``shared``
LAMs draw half of every batch from loco clips and half from mani clips (the paper's balanced sampling).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from wbvla_cli.data.store import ClipStore, PairSampler, StoreError
from wbvla_cli.errors import ConfigError


@dataclass
class Pairs:
    o_t: torch.Tensor  # (B, H, W, 3) uint8
    o_tk: torch.Tensor
    clip: np.ndarray  # (B,) clip index in its store
    store: np.ndarray  # (B,) store index
    t: np.ndarray
    k: np.ndarray


class PairSource:
    """Pair samplers over the clips of one domain (loco or mani) across several stores."""

    def __init__(
        self, stores: list[ClipStore], domain: str | None, split: str, k_seconds: tuple[float, float]
    ):
        self.stores = stores
        self.samplers: list[tuple[int, PairSampler]] = []
        for si, s in enumerate(stores):
            ids = s.select(split=split, domain=domain)
            if not ids:
                continue
            try:
                self.samplers.append((si, s.pair_sampler(k_seconds, clips=ids)))
            except StoreError:
                continue
        self.sizes = np.array([len(p) for _, p in self.samplers], dtype=np.int64)
        if self.sizes.sum() == 0:
            what = f"{domain} clips" if domain else "clips"
            raise ConfigError(
                f"no {what} of split '{split}' longer than the frame gap of {k_seconds[0]:g} s in "
                + ", ".join(str(s.path) for s in stores)
            )
        self.cum = np.cumsum(self.sizes)

    def draw(self, rng: np.random.Generator) -> tuple[int, int, int, int]:
        slot = int(rng.integers(int(self.cum[-1])))
        j = int(np.searchsorted(self.cum, slot, side="right"))
        si, sampler = self.samplers[j]
        local = slot - (int(self.cum[j - 1]) if j else 0)
        clip, t, k = sampler.index(local, float(rng.random()))
        return si, clip, t, k


class PairBatches:
    def __init__(
        self,
        stores: list[ClipStore],
        kind: str,
        k_seconds: tuple[float, float],
        split: str = "train",
        seed: int = 0,
    ):
        self.stores = stores
        self.seed = seed
        if kind == "shared":
            self.sources = [
                PairSource(stores, "loco", split, k_seconds),
                PairSource(stores, "mani", split, k_seconds),
            ]
        else:
            self.sources = [PairSource(stores, kind, split, k_seconds)]

    def batch(self, step: int, batch_size: int, rank: int = 0, world: int = 1) -> Pairs:
        rng = np.random.default_rng([self.seed, step])
        picks = []
        for i in range(batch_size):
            src = self.sources[i % len(self.sources)]  # balanced: alternate domains
            picks.append(src.draw(rng))
        per = batch_size // world
        mine = picks[rank * per : (rank + 1) * per]
        return self.read(mine)

    def read(self, picks: list[tuple[int, int, int, int]]) -> Pairs:
        a, b = [], []
        for si, clip, t, k in picks:
            fa, fb = self.stores[si].read_pair(clip, t, k)
            a.append(fa)
            b.append(fb)
        arr = np.array(picks, dtype=np.int64).reshape(-1, 4)
        return Pairs(
            o_t=torch.from_numpy(np.stack(a)),
            o_tk=torch.from_numpy(np.stack(b)),
            store=arr[:, 0],
            clip=arr[:, 1],
            t=arr[:, 2],
            k=arr[:, 3],
        )


def eval_pairs(
    store: ClipStore, clips: list[int], k_seconds: float, per_clip: int = 8
) -> list[tuple[int, int, int]]:
    """Deterministic pairs for evaluation: ``per_clip`` evenly spaced starts per clip at a fixed gap."""
    out: list[tuple[int, int, int]] = []
    for i in clips:
        c = store.clips[i]
        k = max(1, round(k_seconds * c.fps))
        if c.length <= k:
            continue
        starts = np.unique(np.linspace(0, c.length - 1 - k, per_clip).round().astype(int))
        out.extend((i, int(t), int(k)) for t in starts)
    return out
