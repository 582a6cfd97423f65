"""The VLA tests' shared LAMs: one tiny loco and one tiny mani LAM, trained once per session."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from tests.conftest import TINY, run_cli_here


def _lam(root: Path, kind: str, store: Path) -> str:
    p = run_cli_here("train-lam", "--kind", kind, "--data", str(store), "--steps", "3", *TINY,
                     "--runs-root", str(root), "--json", "--quiet")  # fmt: skip
    assert p.returncode == 0, p.stderr
    return json.loads(p.stdout)["run_dir"]


@pytest.fixture(scope="session")
def lams(loco_store, mani_store, tmp_path_factory):
    root = tmp_path_factory.mktemp("vla_lams")
    return {"loco": _lam(root, "loco", loco_store), "mani": _lam(root, "mani", mani_store)}
