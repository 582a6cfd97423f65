"""What the MFU benchmarks share: the matmul ceiling, measured in the same run as the model."""

from __future__ import annotations

import time
from collections.abc import Callable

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


def measure(step: Callable[[], None], steps: int, batch_size: int) -> dict[str, float]:
    """FLOPs of one training step (forward and backward, torch's FlopCounterMode), its time over ``steps``
    steps after a warm-up step, and the MFU against the matmul ceiling measured right after."""
    from torch.utils.flop_counter import FlopCounterMode

    with FlopCounterMode(display=False) as fc:
        step()
    flops_step = fc.get_total_flops()
    step()
    t = time.perf_counter()
    for _ in range(steps):
        step()
    dt = (time.perf_counter() - t) / steps
    peak = matmul_flops()
    return {
        "gflop_per_step": round(flops_step / 1e9, 2),
        "step_s": round(dt, 4),
        "samples_per_s": round(batch_size / dt, 1),
        "model_gflops": round(flops_step / dt / 1e9, 1),
        "matmul_gflops": round(peak / 1e9, 1),
        "mfu": round(flops_step / dt / peak, 3),
        "threads": torch.get_num_threads(),
    }
