"""Arithmetic written once for numpy and for torch tensors on any device (the Array API standard).

The LMO environment's commands, references, rewards, delays and observations run on numpy next to the C
backend (and on the robot side, which imports no torch), and on torch tensors on the simulator's device next to
MuJoCo Warp, so that a GPU rollout never copies state to the host. The code is the same: it asks an
:class:`Arrays` for its namespace (``array-api-compat``'s wrappers of numpy and torch, which agree on names,
keywords and broadcasting), its device and float type, and its random draws.

Random draws differ by backend: numpy draws come from a ``numpy.random.Generator`` in exactly the calls the
numpy code made before (same streams, same results), torch draws from a ``torch.Generator`` on the device.
"""

from __future__ import annotations

from typing import Any

import numpy as np


class Arrays:
    """A namespace (``xp``), a device and a float type, and random draws on them."""

    def __init__(self, xp: Any, device: Any, dtype: Any, rng: Any):
        self.xp, self.device, self.float, self.rng = xp, device, dtype, rng
        self.is_numpy = not _is_torch_namespace(xp)

    # ------------------------------------------------------------------ constructors
    @classmethod
    def numpy(cls, rng: np.random.Generator | None = None) -> Arrays:
        import array_api_compat.numpy as xnp

        return cls(xnp, "cpu", np.float64, rng if rng is not None else np.random.default_rng(0))

    @classmethod
    def torch(cls, device: str = "cpu", seed: int = 0, dtype: Any = None) -> Arrays:
        import array_api_compat.torch as xt
        import torch

        g = torch.Generator(device=device)
        g.manual_seed(int(seed))
        return cls(xt, torch.device(device), dtype or torch.float64, g)

    # ------------------------------------------------------------------ arrays
    def zeros(self, shape, dtype: Any = None):
        return self.xp.zeros(shape, dtype=dtype or self.float, device=self.device)

    def full(self, shape, value, dtype: Any = None):
        return self.xp.full(shape, value, dtype=dtype or self.float, device=self.device)

    def ones_bool(self, shape):
        return self.xp.ones(shape, dtype=self.xp.bool, device=self.device)

    def zeros_bool(self, shape):
        return self.xp.zeros(shape, dtype=self.xp.bool, device=self.device)

    def zeros_int(self, shape):
        return self.xp.zeros(shape, dtype=self.xp.int64, device=self.device)

    def asarray(self, x, dtype: Any = None):
        """``x`` (a list, a numpy array or a tensor) on this backend's device, in ``dtype`` (default: float)."""
        if not self.is_numpy and isinstance(x, np.ndarray):
            import torch

            return torch.as_tensor(x).to(device=self.device, dtype=dtype or self.float)
        return self.xp.asarray(x, dtype=dtype or self.float, device=self.device)

    def index(self, ids):
        """Integer indices (a numpy array, a list or a tensor) as this backend's index array."""
        return self.asarray(ids, dtype=self.xp.int64)

    def arange(self, n: int):
        return self.xp.arange(n, dtype=self.xp.int64, device=self.device)

    def flatnonzero(self, mask):
        return self.xp.nonzero(mask)[0]

    def copy(self, x):
        return x.copy() if self.is_numpy else x.clone()

    def to_numpy(self, x) -> np.ndarray:
        return x.detach().cpu().numpy() if hasattr(x, "detach") else np.asarray(x)

    # ------------------------------------------------------------------ random draws
    def uniform(self, lo, hi, size):
        """U[lo, hi) of shape ``size`` (lo, hi: scalars or arrays broadcasting to it)."""
        if self.is_numpy:
            return self.rng.uniform(lo, hi, size=size)
        import torch

        u = torch.rand(_shape(size), generator=self.rng, device=self.device, dtype=self.float)
        lo_, hi_ = self._scalar_or_array(lo), self._scalar_or_array(hi)
        return lo_ + (hi_ - lo_) * u

    def random(self, size):
        if self.is_numpy:
            return self.rng.random(size)
        import torch

        return torch.rand(_shape(size), generator=self.rng, device=self.device, dtype=self.float)

    def normal(self, std: float, size):
        if self.is_numpy:
            return self.rng.normal(0.0, std, size=size)
        import torch

        return std * torch.randn(_shape(size), generator=self.rng, device=self.device, dtype=self.float)

    def integers(self, lo: int, hi: int, size):
        """Integers in [lo, hi)."""
        if self.is_numpy:
            return self.rng.integers(lo, hi, size=size)
        import torch

        return torch.randint(int(lo), int(hi), _shape(size), generator=self.rng, device=self.device)

    def choice(self, values, size, p=None):
        """Draws from ``values`` (an int k: range(k); or a list of floats) with probabilities ``p``."""
        if self.is_numpy:
            return self.rng.choice(values, size=size, p=p)
        import torch

        k = int(values) if isinstance(values, (int, np.integer)) else len(values)
        n = int(np.prod(_shape(size)))
        if p is None:
            i = torch.randint(0, k, (n,), generator=self.rng, device=self.device)
        else:
            w = torch.as_tensor(np.asarray(p, dtype=np.float64), device=self.device)
            i = torch.multinomial(w, n, replacement=True, generator=self.rng)
        i = i.reshape(_shape(size))
        if isinstance(values, (int, np.integer)):
            return i
        return self.asarray(list(values))[i]

    def _scalar_or_array(self, x):
        return x if isinstance(x, (int, float)) else self.asarray(x)


def _shape(size) -> tuple[int, ...]:
    return (int(size),) if isinstance(size, (int, np.integer)) else tuple(int(s) for s in size)


def _is_torch_namespace(xp: Any) -> bool:
    return getattr(xp, "__name__", "").endswith(".torch")


def arrays_of(rng_or_arrays: Any) -> Arrays:
    """An :class:`Arrays` as given, or numpy around a ``numpy.random.Generator`` (what callers passed before)."""
    if isinstance(rng_or_arrays, Arrays):
        return rng_or_arrays
    return Arrays.numpy(rng_or_arrays)


def namespace(*arrays: Any) -> Any:
    """The Array API namespace of ``arrays`` (numpy or torch)."""
    from array_api_compat import array_namespace

    return array_namespace(*arrays)
