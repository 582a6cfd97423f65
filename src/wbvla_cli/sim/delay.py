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


class FractionalDelay:
    """Observation lag at a finer resolution than the control period, by linear interpolation.

    Values are pushed once per control period; a lag of ``d`` physics substeps with ``decimation``
    substeps per period reads ``d / decimation`` periods back, interpolating between the two stored
    periods around it (the signal is assumed to move linearly within a period).
    """

    def __init__(self, num_envs: int, dim: int, max_lag_substeps: int, decimation: int):
        self.dec = int(decimation)
        self.line = DelayLine(num_envs, dim, max_lag_substeps // self.dec + 1)
        self.lag = np.zeros(num_envs, dtype=np.int64)

    def set_lags(self, lags: np.ndarray, ids: np.ndarray) -> None:
        self.lag[ids] = lags

    def push(self, x: np.ndarray) -> None:
        self.line.push(x)

    def reset(self, ids: np.ndarray, x: np.ndarray) -> None:
        self.line.reset(ids, x)

    def get(self) -> np.ndarray:
        k = self.lag // self.dec
        frac = ((self.lag % self.dec) / self.dec)[:, None]
        buf, head = self.line.buf, self.line.head
        size = buf.shape[0]
        env = self.line._env
        a = buf[(head - k) % size, env]
        b = buf[(head - k - 1) % size, env]
        return a + (b - a) * frac
