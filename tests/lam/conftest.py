from __future__ import annotations

import pytest


def _store(root, kind: str, clips: int, size: int = 64, seed: int = 3):
    from wbvla_cli.data.collect import CollectConfig, generate_synthetic
    from wbvla_cli.data.store import StoreWriter

    w = StoreWriter(root, size, size, val_fraction=0.25)
    generate_synthetic(
        w,
        CollectConfig(
            mode="synthetic",
            synthetic=kind,
            clips=clips,
            size=size,
            workers=1,
            seed=seed,
            clip_seconds=2.0 if kind == "loco" else 2.0,
        ),
    )
    w.ensure_val()
    return root


@pytest.fixture(scope="session")
def loco_store(tmp_path_factory):
    return _store(tmp_path_factory.mktemp("loco") / "store", "loco", 16)


@pytest.fixture(scope="session")
def mani_store(tmp_path_factory):
    return _store(tmp_path_factory.mktemp("mani") / "store", "mani", 6)


TINY = [
    "--width",
    "32",
    "--depth",
    "1",
    "--decoder-depth",
    "1",
    "--heads",
    "2",
    "--batch-size",
    "8",
    "--image-size",
    "64",
    "--patch",
    "16",
    "--code-dim",
    "8",
    "--val-every",
    "10",
    "--threads",
    "1",
]
