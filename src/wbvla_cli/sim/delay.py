"""Per-environment delay lines for action and observation lag (in control steps)."""

from __future__ import annotations

import numpy as np


class DelayLine:
    """A ring buffer of the last ``max_delay + 1`` values of an (N, D) signal.

    ``push(x)`` stores the newest value; ``get()`` returns, for env i, the value pushed
    ``delays[i]`` pushes ago (0: the newest). ``reset(ids, x)`` fills an env's history with ``x``,
    so a freshly reset env sees no stale values.
    """

    def __init__(self, num_envs: int, dim: int, max_delay: int):
        if max_delay < 0:
            raise ValueError("max_delay must be >= 0")
        self.max_delay = int(max_delay)
        self.buf = np.zeros((self.max_delay + 1, num_envs, dim))
        self.head = 0
        self.delays = np.zeros(num_envs, dtype=np.int64)
        self._env = np.arange(num_envs)

    def set_delays(self, delays: np.ndarray, ids: np.ndarray | None = None) -> None:
        delays = np.asarray(delays, dtype=np.int64)
        if (delays < 0).any() or (delays > self.max_delay).any():
            raise ValueError(f"delays must lie in [0, {self.max_delay}]")
        if ids is None:
            self.delays[:] = delays
        else:
            self.delays[ids] = delays

    def push(self, x: np.ndarray) -> None:
        self.head = (self.head + 1) % self.buf.shape[0]
        self.buf[self.head] = x

    def get(self) -> np.ndarray:
        idx = (self.head - self.delays) % self.buf.shape[0]
        return self.buf[idx, self._env]

    def reset(self, ids: np.ndarray, x: np.ndarray) -> None:
        self.buf[:, ids] = x
