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


def lr_at(step: int, loop: LoopConfig, budget_position: float = 0.0) -> float:
    """Linear warmup over ``warmup_steps``, then cosine decay to ``min_lr_ratio * lr``.

    The decay's position is the further along of two: the steps done towards ``steps``, and
    ``budget_position`` (the share of a wall-clock budget spent, in [0, 1]). With ``--minutes`` and a
    ``--steps`` the budget will not reach, the decay therefore ends when the budget does, not never.
    """
    if step < loop.warmup_steps:
        return loop.lr * (step + 1) / loop.warmup_steps
    u = (step - loop.warmup_steps) / max(1, loop.steps - loop.warmup_steps)
    u = min(max(u, budget_position), 1.0)
    r = loop.min_lr_ratio
    return loop.lr * (r + (1 - r) * 0.5 * (1 + math.cos(math.pi * u)))


def decay_position(lr: float, loop: LoopConfig) -> float:
    """Where in the cosine decay (0: its start, 1: its floor) the learning rate ``lr`` lies: the inverse of
    :func:`lr_at` past warmup, so that a resumed run goes on decaying from the rate it stopped at."""
    r = loop.min_lr_ratio
    if loop.lr <= 0 or r >= 1:
        return 0.0
    c = (lr / loop.lr - r) / (1 - r) * 2 - 1  # cos(pi u)
    return math.acos(min(max(c, -1.0), 1.0)) / math.pi


def loop_from(cfg: Any) -> LoopConfig:
    """The LoopConfig of a stage config whose fields share its names (steps, lr, warmup_steps, ...)."""
    return LoopConfig(**{f.name: getattr(cfg, f.name) for f in fields(LoopConfig) if hasattr(cfg, f.name)})
