"""Reference controllers shipped inside the package, found by name (``--policy x2-lmo``, ``lmo:x2-lmo``).

Each is an export directory (``policy.onnx``, ``policy.pt`` TorchScript, ``policy.json`` sidecar) under
``wbvla_cli/reference_controllers/<name>/``, with a ``training.json`` record of how it was trained (docs/model_card_x2.md).
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path

SHIPPED = ("x2-lmo", "x2-velocity")


def path(name: str) -> Path | None:
    """The export directory of a shipped policy, or None when ``name`` is not one (or is not installed)."""
    if name not in SHIPPED:
        return None
    p = Path(str(resources.files("wbvla_cli.reference_controllers") / name))
    return p if (p / "policy.json").is_file() else None


def available() -> tuple[str, ...]:
    return tuple(n for n in SHIPPED if path(n) is not None)
