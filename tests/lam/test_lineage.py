"""Parents are opened with their COMPLETE check and recorded in the manifest; format versions are checked."""

from __future__ import annotations

import json
import shutil

import pytest

from tests.conftest import TINY, assert_one_line_error, run_cli_here
from wbvla_cli.runs import Run, RunInfo


def _collect_run(tmp_path, store, complete: bool):
    run = Run.create(tmp_path / "runs", "collect-ego", "copied", {}, kind="loco")
    shutil.copytree(store, run.path / "store")
    if complete:
        run.finish({})
    return run.path


def test_train_lam_records_its_store_parent_and_refuses_an_incomplete_one(loco_store, tmp_path):
    broken = _collect_run(tmp_path, loco_store, complete=False)
    p = run_cli_here(
        "train-lam", "--kind", "loco", "--data", str(broken), *TINY, "--runs-root", str(tmp_path / "a")
    )
    assert_one_line_error(p, "incomplete")
    assert not (tmp_path / "a").exists()
    parent = _collect_run(tmp_path, loco_store, complete=True)
    p = run_cli_here("train-lam", "--kind", "loco", "--data", str(parent), "--steps", "2", *TINY,
                     "--runs-root", str(tmp_path / "b"), "--json", "--quiet")  # fmt: skip
    assert p.returncode == 0, p.stderr
    info = RunInfo.load(json.loads(p.stdout)["run_dir"])
    (entry,) = info.manifest["inputs"]
    assert entry["stage"] == "collect-ego" and entry["run"] == str(parent)
    assert entry["manifest_sha256"] == RunInfo.load(parent).as_input()["manifest_sha256"]
    # a bare store (no run around it) is named by its index's hash
    from wbvla_cli.data.store import store_input

    assert len(store_input(loco_store)["index_sha256"]) == 64


def test_a_lam_of_another_format_version_is_refused(tmp_path):
    from wbvla_cli.errors import ConfigError
    from wbvla_cli.lam.train import FORMAT, load_lam

    run = Run.create(tmp_path, "train-lam", "future", {}, kind="loco")
    run.write_json("lam.json", {"format": FORMAT, "format_version": 99})
    run.finish({})
    with pytest.raises(ConfigError, match="format version 99"):
        load_lam(run.path)


def test_a_policy_sidecar_of_another_version_is_refused(tmp_path):
    from wbvla_cli import reference_controllers as policies
    from wbvla_cli.errors import ConfigError
    from wbvla_cli.lmo.export import ExportedPolicy

    d = tmp_path / "future"
    shutil.copytree(policies.path("x2-lmo"), d)
    meta = json.loads((d / "policy.json").read_text())
    (d / "policy.json").write_text(json.dumps({**meta, "version": 99}))
    with pytest.raises(ConfigError, match="sidecar version 99"):
        ExportedPolicy(d)


def test_shipped_init_checkpoints_load_without_pickle():
    import torch

    from tests.conftest import REPO

    models = sorted((REPO / "reference" / "train-lmo").glob("*/stage*/model.pt"))
    assert models
    for m in models:
        d = torch.load(m, weights_only=True, map_location="cpu")
        assert {"actor_state_dict", "critic_state_dict", "iter"} <= set(d)
