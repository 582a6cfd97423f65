"""The loop's configuration and learning-rate schedule: plain Python, so that configs import it without torch."""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import Any


@dataclass(frozen=True)
class LoopConfig:
    steps: int
    lr: float
    warmup_steps: int = 100
    min_lr_ratio: float = 0.1  # the cosine ends at lr * min_lr_ratio
    weight_decay: float = 0.01
    betas: tuple[float, float] = (0.9, 0.95)
    grad_clip: float = 1.0  # max global gradient norm (0: no clipping)
    minutes: float = 0.0  # wall-clock budget (0: none)
    log_every: int = 10
    val_every: int = 200
    checkpoint_every: int = 200
    amp: str = "auto"  # auto (bf16 on CUDA), bf16, off


def lr_at(step: int, loop: LoopConfig) -> float:
    """Linear warmup over ``warmup_steps``, then cosine decay to ``min_lr_ratio * lr`` at ``steps``."""
    if step < loop.warmup_steps:
        return loop.lr * (step + 1) / loop.warmup_steps
    u = (step - loop.warmup_steps) / max(1, loop.steps - loop.warmup_steps)
    r = loop.min_lr_ratio
    return loop.lr * (r + (1 - r) * 0.5 * (1 + math.cos(math.pi * min(u, 1.0))))


def loop_from(cfg: Any) -> LoopConfig:
    """The LoopConfig of a stage config whose fields share its names (steps, lr, warmup_steps, ...)."""
    return LoopConfig(**{f.name: getattr(cfg, f.name) for f in fields(LoopConfig) if hasattr(cfg, f.name)})
