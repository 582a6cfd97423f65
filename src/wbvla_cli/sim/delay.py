"""Per-environment delay lines for action and observation lag (in control steps), on numpy or on torch tensors
(an :class:`~wbvla_cli.arrays.Arrays`)."""

from __future__ import annotations

from typing import Any

import numpy as np

from wbvla_cli.arrays import Arrays


class DelayLine:
    """A ring buffer of the last ``max_delay + 1`` values of an (N, D) signal.

    ``push(x)`` stores the newest value; ``get()`` returns, for env i, the value pushed
    ``delays[i]`` pushes ago (0: the newest). ``reset(ids, x)`` fills an env's history with ``x``,
    so a freshly reset env sees no stale values.
    """

    def __init__(self, num_envs: int, dim: int, max_delay: int, arrays: Arrays | None = None):
        if max_delay < 0:
            raise ValueError("max_delay must be >= 0")
        self.A = A = arrays or Arrays.numpy()
        self.max_delay = int(max_delay)
        self.buf = A.zeros((self.max_delay + 1, num_envs, dim))
        self.head = 0
        self.delays = A.zeros_int(num_envs)
        self._env = A.arange(num_envs)

    def set_delays(self, delays, ids=None) -> None:
        d = np.asarray(self.A.to_numpy(delays), dtype=np.int64)
        if (d < 0).any() or (d > self.max_delay).any():
            raise ValueError(f"delays must lie in [0, {self.max_delay}]")
        d_ = self.A.index(d)
        if ids is None:
            self.delays[:] = d_
        else:
            self.delays[self.A.index(ids)] = d_

    def push(self, x: Any) -> None:
        self.head = (self.head + 1) % self.buf.shape[0]
        self.buf[self.head] = x

    def get(self) -> Any:
        idx = (self.head - self.delays) % self.buf.shape[0]
        return self.buf[idx, self._env]

    def reset(self, ids: Any, x: Any) -> None:
        self.buf[:, ids] = x


class FractionalDelay:
    """Observation lag at a finer resolution than the control period, by linear interpolation.

    Values are pushed once per control period; a lag of ``d`` physics substeps with ``decimation``
    substeps per period reads ``d / decimation`` periods back, interpolating between the two stored
    periods around it (the signal is assumed to move linearly within a period).
    """

    def __init__(self, num_envs: int, dim: int, max_lag_substeps: int, decimation: int,
                 arrays: Arrays | None = None):  # fmt: skip
        self.dec = int(decimation)
        self.line = DelayLine(num_envs, dim, max_lag_substeps // self.dec + 1, arrays)
        self.lag = self.line.A.zeros_int(num_envs)

    def set_lags(self, lags: np.ndarray, ids: np.ndarray) -> None:
        self.lag[ids] = lags

    def push(self, x: Any) -> None:
        self.line.push(x)

    def reset(self, ids: Any, x: Any) -> None:
        self.line.reset(ids, x)

    def get(self) -> Any:
        k = self.lag // self.dec
        frac = ((self.lag % self.dec) / self.dec)[:, None]
        buf, head = self.line.buf, self.line.head
        size = buf.shape[0]
        env = self.line._env
        a = buf[(head - k) % size, env]
        b = buf[(head - k - 1) % size, env]
        return a + (b - a) * frac
