"""What the MFU benchmarks share: the matmul ceiling, measured in the same run as the model."""

from __future__ import annotations

import time

import torch


def matmul_flops(n: int = 2048, reps: int = 6) -> float:
    a, b = torch.randn(n, n), torch.randn(n, n)
    a @ b
    best = 0.0
    for _ in range(reps):
        t = time.perf_counter()
        a @ b
        best = max(best, 2 * n**3 / (time.perf_counter() - t))
    return best
