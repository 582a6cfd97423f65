"""The latent cross-entropy kept during finetuning (``--latent-weight W``, paper silent; an option to measure).

Finetuning on actions alone may overwrite what latent pretraining taught the VLA. With ``W > 0`` the LAMs that
labelled the pretraining data (named in the pretrained run's ``vla.json``) label every demonstration step t
with its latent actions, each head from (o_t, o_t+k) at its own frame gap as in pretraining, and the loss adds
``W * CE(c | o_t, l)`` (summed over heads) to the action loss; steps whose o_t+k lies past the clip's end carry
no label. Held-out top-1 of the codes is reported either way it is on, so a run shows what the VLA still knows.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

from wbvla_cli.errors import ConfigError
from wbvla_cli.finetune.data import Demos

IGNORE = -100  # no label (cross-entropy's ignore_index)


def load_heads(heads: dict[str, Any], image_size: int, device: str = "cpu") -> list:
    """The pretrained VLA's LAMs (vla.labels.Lam) from its ``vla.json`` heads (head -> {"lam": run, ...}),
    checked against the demonstrations' image size."""
    from wbvla_cli.lam.train import load_lam
    from wbvla_cli.vla.labels import Lam
    from wbvla_cli.vla.stage import LAM_KIND

    lams = []
    for head, h in heads.items():
        try:
            backbone, model, meta, info = load_lam(h["lam"], LAM_KIND[head], device)
        except ConfigError as e:
            raise ConfigError(f"--latent-weight: the VLA's {head} LAM: {e}") from None
        if int(meta["image_size"]) != image_size:
            raise ConfigError(f"--latent-weight: the {head} LAM {info.path} reads {meta['image_size']}px frames, "
                              f"the demonstrations hold {image_size}px")  # fmt: skip
        lams.append(Lam(head, backbone, model, meta, str(info.path), info.as_input()["manifest_sha256"]))
    return lams


@torch.no_grad()
def label(demos: Demos, lams: list, device: str = "cpu", batch: int = 64) -> dict[str, list[np.ndarray]]:
    """head -> per clip (T, tokens) int64 codes of (o_t, o_t+k_head); IGNORE where t + k_head is past the end."""
    from wbvla_cli.vla.labels import gap_frames

    out: dict[str, list[np.ndarray]] = {}
    for lam in lams:
        per_clip = []
        for frames, fps in zip(demos.frames, demos.fps, strict=True):
            k = gap_frames(lam.gap_s, fps)
            codes = np.full((len(frames), lam.tokens), IGNORE, np.int64)
            for i in range(0, max(len(frames) - k, 0), batch):
                j = min(i + batch, len(frames) - k)
                a = lam.backbone(torch.from_numpy(np.ascontiguousarray(frames[i:j])).to(device))
                b = lam.backbone(torch.from_numpy(np.ascontiguousarray(frames[i + k : j + k])).to(device))
                codes[i:j] = lam.model.encode(a, b).cpu().numpy()
            per_clip.append(codes)
        out[lam.head] = per_clip
    return out


def ce(logits: dict[str, torch.Tensor], codes: dict[str, torch.Tensor]) -> torch.Tensor:
    """Cross-entropy of the labelled codes, summed over heads (positions without a label left out)."""
    import torch.nn.functional as F

    total = torch.zeros((), device=next(iter(logits.values())).device)
    for h, lg in logits.items():
        y = codes[h].flatten()
        if bool((y != IGNORE).any()):
            total = total + F.cross_entropy(lg.flatten(0, 1).float(), y, ignore_index=IGNORE)
    return total
