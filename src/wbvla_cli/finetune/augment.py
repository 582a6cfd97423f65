"""Image augmentation of the training batches (never of held-out or executed frames).

With 50 demonstrations per task a visuomotor policy sees each view a handful of times, and in closed loop it
meets views a few pixels or a few percent of light away from every recorded one (its own slightly different
path, a head that bobs). Two cheap, standard remedies, both off by default and measured in docs/vla.md:

- a random shift of up to ``shift`` pixels, the frame padded by replicating its edge and cropped back
  (DrQ, Kostrikov et al. 2020; the random crop of Diffusion Policy and ACT's successors);
- a brightness and contrast jitter of up to ``color`` (a factor drawn from [1 - color, 1 + color] each).

Draws come from a generator seeded per step, so a resumed run sees the batches it would have seen.
"""

from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F


def augment(
    images: torch.Tensor, rng: np.random.Generator, shift: int = 0, color: float = 0.0
) -> torch.Tensor:
    """(B, H, W, 3) uint8 -> (B, H, W, 3) uint8, each image shifted and jittered on its own draws."""
    if shift <= 0 and color <= 0:
        return images
    b, h, w, _ = images.shape
    x = images.permute(0, 3, 1, 2).float()  # (B, 3, H, W)
    if shift > 0:
        padded = F.pad(x, (shift, shift, shift, shift), mode="replicate")
        dy, dx = rng.integers(0, 2 * shift + 1, (2, b))
        x = torch.stack([padded[i, :, dy[i] : dy[i] + h, dx[i] : dx[i] + w] for i in range(b)])
    if color > 0:
        bright = torch.from_numpy(rng.uniform(1 - color, 1 + color, (b, 1, 1, 1))).float().to(x.device)
        contrast = torch.from_numpy(rng.uniform(1 - color, 1 + color, (b, 1, 1, 1))).float().to(x.device)
        mean = x.mean(dim=(1, 2, 3), keepdim=True)
        x = (x - mean) * contrast + mean * bright
    return x.round().clamp(0, 255).to(torch.uint8).permute(0, 2, 3, 1).contiguous()
