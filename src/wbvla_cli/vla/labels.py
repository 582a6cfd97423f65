"""Latent labels: every LAM encodes every (o_t, o_t+k) pair of every store, at its own frame gap.

A sample is (store, clip, t): the image o_t, the clip's instruction, and one code sequence per head
(``mani``, ``loco``) from that head's LAM, each computed from (o_t, o_t+k_head) with
k_head = round(mean frame gap of the LAM's training x the clip's fps). Samples start every ``stride`` frames
where both gaps fit in the clip. The labels are computed once and cached in the run (``labels.h5``) with the
LAM runs' manifest hashes and the stores' index hashes; ``--resume`` reuses them when those still match.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import h5py
import numpy as np
import torch

from wbvla_cli import fsutil
from wbvla_cli.data.store import ClipStore
from wbvla_cli.errors import ConfigError
from wbvla_cli.vla.instructions import instruction_for

FORMAT = "wbvla-vla-labels"
FORMAT_VERSION = 1


@dataclass
class Lam:
    """A loaded LAM, the head it labels and its identity for the cache."""

    head: str
    backbone: Any
    model: Any
    meta: dict[str, Any]
    run: str
    manifest_sha256: str

    @property
    def gap_s(self) -> float:
        return 0.5 * float(sum(self.meta["k_seconds"]))

    @property
    def codebook_size(self) -> int:
        return int(self.meta["arch"]["codebook_size"])

    @property
    def tokens(self) -> int:
        return int(self.meta["arch"]["latent_tokens"])


@dataclass
class LabelSet:
    store: np.ndarray  # (N,) int16
    clip: np.ndarray  # (N,) int32, clip index within its store
    t: np.ndarray  # (N,) int32, frame index of o_t within the clip
    val: np.ndarray  # (N,) bool, the clip is in the store's val split
    instruction: np.ndarray  # (N,) int32 into ``instructions``
    instructions: list[str]
    codes: dict[str, np.ndarray]  # head -> (N, tokens) int16
    codebook: dict[str, int]  # head -> codebook size
    meta: dict[str, Any] = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.t)


def gap_frames(gap_s: float, fps: float) -> int:
    return max(1, int(round(gap_s * fps)))


def plan(
    stores: list[ClipStore], lams: list[Lam], stride: int
) -> tuple[list[tuple[int, int, int]], list[str], list[int]]:
    """(store, clip, t) of every sample, the instruction list and each sample's instruction index.

    A store that yields no sample (every clip shorter than the longest gap) is a one-line error."""
    samples: list[tuple[int, int, int]] = []
    texts: dict[str, int] = {}
    instr: list[int] = []
    for si, s in enumerate(stores):
        n0 = len(samples)
        for ci, c in enumerate(s.clips):
            kmax = max(gap_frames(lam.gap_s, c.fps) for lam in lams)
            if c.length <= kmax:
                continue
            text = instruction_for(c, s.segment_attrs(ci))
            idx = texts.setdefault(text, len(texts))
            for t in range(0, c.length - kmax, stride):
                samples.append((si, ci, t))
                instr.append(idx)
        if len(samples) == n0:
            heads = ", ".join(f"{lam.head} {lam.gap_s:.2f} s" for lam in lams)
            raise ConfigError(
                f"store {s.path} has no clips for the requested heads: none is longer than the LAMs' frame gaps "
                f"({heads})"
            )
    return samples, list(texts), instr


@torch.no_grad()
def compute(
    stores: list[ClipStore],
    lams: list[Lam],
    planned: tuple[list[tuple[int, int, int]], list[str], list[int]],
    device: str = "cpu",
    batch: int = 64,
    progress: Callable[[int], None] | None = None,
) -> LabelSet:
    """Encode the samples of ``planned`` (what :func:`plan` returned) with every LAM."""
    samples, texts, instr = planned
    codes = {lam.head: np.zeros((len(samples), lam.tokens), dtype=np.int16) for lam in lams}
    for i in range(0, len(samples), batch):
        chunk = samples[i : i + batch]
        for lam in lams:
            a, b = [], []
            for si, ci, t in chunk:
                s = stores[si]
                fa, fb = s.read_pair(ci, t, gap_frames(lam.gap_s, s.clips[ci].fps))
                a.append(fa)
                b.append(fb)
            x_t = lam.backbone(torch.from_numpy(np.stack(a)).to(device))
            x_tk = lam.backbone(torch.from_numpy(np.stack(b)).to(device))
            codes[lam.head][i : i + len(chunk)] = lam.model.encode(x_t, x_tk).cpu().numpy()
        if progress is not None:
            progress(len(chunk))
    arr = np.asarray(samples, dtype=np.int64).reshape(-1, 3)
    val = np.array([stores[si].clips[ci].split == "val" for si, ci, _ in samples], dtype=bool)
    return LabelSet(
        store=arr[:, 0].astype(np.int16), clip=arr[:, 1].astype(np.int32), t=arr[:, 2].astype(np.int32), val=val,
        instruction=np.asarray(instr, dtype=np.int32), instructions=texts, codes=codes,
        codebook={lam.head: lam.codebook_size for lam in lams},
    )  # fmt: skip


def identity(stores: list[ClipStore], lams: list[Lam], stride: int) -> dict[str, Any]:
    """What the cached labels depend on: the LAM runs, the stores' indexes, the stride."""
    return {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "lams": {lam.head: {"run": lam.run, "manifest_sha256": lam.manifest_sha256} for lam in lams},
        "stores": [fsutil.sha256_file(Path(s.path) / "index.h5") for s in stores],
        "stride": int(stride),
    }


def save(path: Path, labels: LabelSet, ident: dict[str, Any]) -> None:
    with fsutil.atomic_path(path) as tmp, h5py.File(tmp, "w") as f:
        f.attrs["identity"] = json.dumps(ident, sort_keys=True)
        f.attrs["instructions"] = json.dumps(labels.instructions)
        f.attrs["codebook"] = json.dumps(labels.codebook)
        for name in ("store", "clip", "t", "val", "instruction"):
            f.create_dataset(name, data=getattr(labels, name))
        for head, c in labels.codes.items():
            f.create_dataset(f"codes/{head}", data=c)


def load_any(path: Path) -> LabelSet:
    """The labels rank 0 wrote (other ranks read them after a barrier)."""
    got = load(path, None)
    if got is None:
        raise ConfigError(f"latent labels {path} cannot be read")
    return got


def load(path: Path, ident: dict[str, Any] | None) -> LabelSet | None:
    """The cached labels, or None when there are none or they were made from other LAMs or stores
    (``ident`` None: whatever they were made from)."""
    if not path.is_file():
        return None
    try:
        with h5py.File(path, "r") as f:
            if ident is not None and json.loads(f.attrs["identity"]) != json.loads(
                json.dumps(ident, sort_keys=True)
            ):
                return None
            codes = {h: f[f"codes/{h}"][()] for h in f["codes"]}
            return LabelSet(
                store=f["store"][()], clip=f["clip"][()], t=f["t"][()], val=f["val"][()],
                instruction=f["instruction"][()], instructions=json.loads(f.attrs["instructions"]), codes=codes,
                codebook={k: int(v) for k, v in json.loads(f.attrs["codebook"]).items()},
            )  # fmt: skip
    except (OSError, KeyError, ValueError):
        return None
