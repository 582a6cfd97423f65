from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

os.environ.setdefault("MUJOCO_GL", "egl")
if os.environ.get("PYTEST_XDIST_WORKER"):
    # beside other workers (one per core), a worker and the CLI runs it starts take one thread each
    os.environ.setdefault("OMP_NUM_THREADS", "1")
REPO = Path(__file__).resolve().parents[1]


def load_example(name: str):
    """A script of examples/ as a module (its functions tested in process)."""
    import importlib.util

    spec = importlib.util.spec_from_file_location(name, REPO / "examples" / f"{name}.py")
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def run_cli(
    *args: str, cwd: Path | None = None, timeout: float = 300, check: bool = False
) -> subprocess.CompletedProcess:
    """Run the real CLI in a subprocess (``python -m wbvla_cli``)."""
    env = {**os.environ, "MUJOCO_GL": "egl", "PYTHONUNBUFFERED": "1"}
    proc = subprocess.run(
        [sys.executable, "-m", "wbvla_cli", *args],
        cwd=cwd,
        env=env,
        capture_output=True,
        text=True,
        timeout=timeout,
    )
    if check and proc.returncode != 0:
        raise AssertionError(f"wbvla {' '.join(args)} failed ({proc.returncode}):\n{proc.stderr}")
    return proc


def run_cli_here(*args: str) -> subprocess.CompletedProcess:
    """Run the CLI's entry point in this process (for inputs refused before any work starts: a fraction of a
    second instead of a fresh interpreter's import time). Same result type as :func:`run_cli`."""
    import contextlib
    import io

    from wbvla_cli.cli.app import main

    out, err = io.StringIO(), io.StringIO()
    code: int | str | None = 0
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            main(list(args))
        except SystemExit as e:
            code = e.code
    rc = code if isinstance(code, int) else (0 if code is None else 1)
    return subprocess.CompletedProcess(["wbvla", *args], rc, out.getvalue(), err.getvalue())


def one_and_two_processes(args: list[str], root: Path, port: int) -> tuple[dict, dict]:
    """The --json results of ``wbvla ARGS`` in one process and under torchrun with two (gloo)."""
    env = {**os.environ, "MUJOCO_GL": "egl", "OMP_NUM_THREADS": "1"}
    one = subprocess.run([sys.executable, "-m", "wbvla_cli", *args, "--runs-root", str(root / "one")],
                         env=env, capture_output=True, text=True, timeout=300)  # fmt: skip
    assert one.returncode == 0, one.stderr
    two = subprocess.run([sys.executable, "-m", "torch.distributed.run", "--nproc_per_node", "2", "--master_port",
                          str(port), "-m", "wbvla_cli", *args, "--runs-root", str(root / "two")],
                         env=env, capture_output=True, text=True, timeout=300)  # fmt: skip
    assert two.returncode == 0, two.stderr
    return json.loads(one.stdout), json.loads([ln for ln in two.stdout.splitlines() if ln.startswith("{")][0])


def cart_episode(pol, seconds: float = 1.5):
    """A short cart-pushing episode (scene 0 of seed 0, 64 px head images, the kinematic executor) driven by
    ``pol``: its result and one row per tick, the executed arm, gripper and command."""
    import dataclasses

    import numpy as np

    from wbvla_cli import tasks
    from wbvla_cli.robots import registry
    from wbvla_cli.tasks import executors
    from wbvla_cli.tasks.episode import run_episode
    from wbvla_cli.tasks.world import TaskWorld

    robot, task = registry.get("x2"), tasks.get("cart-pushing")
    layout = dataclasses.replace(
        task.layout(np.random.default_rng([0, 0]), "default", 0), max_seconds=seconds
    )
    world = TaskWorld(robot, layout)
    rows: list = []
    try:
        r = run_episode(task, world, pol, executors.make("kinematic", robot), variant="default", seed=0, episode=0,
                        image_size=64, recorder=lambda o, a, g, c, f: rows.append(np.r_[a, g, c]))  # fmt: skip
    finally:
        world.close()
    return r, np.asarray(rows)


def assert_one_line_error(proc: subprocess.CompletedProcess, *fragments: str) -> None:
    assert proc.returncode != 0, proc.stdout
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1, proc.stderr
    assert lines[0].startswith("error: "), lines[0]
    assert "Traceback" not in proc.stderr
    for f in fragments:
        assert f.lower() in lines[0].lower(), (f, lines[0])


@pytest.fixture
def cli():
    return run_cli


def builtin_robots() -> list[str]:
    from wbvla_cli.robots import g1, registry

    return [n for n in registry.names() if n != "g1" or g1.available()]


@pytest.fixture(scope="session")
def tiny_lmo_run(tmp_path_factory) -> Path:
    """A complete one-iteration train-lmo run of the default robot (an exported, untrained controller)."""
    import json

    root = tmp_path_factory.mktemp("lmo_runs")
    p = run_cli(
        "train-lmo",
        "--iterations",
        "1",
        "--num-envs",
        "16",
        "--threads",
        "1",
        "--json",
        "--runs-root",
        str(root),
    )
    assert p.returncode == 0, p.stderr[-2000:]
    return Path(json.loads(p.stdout)["run_dir"])


# ----------------------------------------------------------------- small clip stores (LAM and VLA tests)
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


# ----------------------------------------------------------------- tiny LAMs (VLA and finetune tests)
def _tiny_lam(root: Path, kind: str, store: Path) -> str:
    p = run_cli_here("train-lam", "--kind", kind, "--data", str(store), "--steps", "3", *TINY,
                     "--runs-root", str(root), "--json", "--quiet")  # fmt: skip
    assert p.returncode == 0, p.stderr
    return json.loads(p.stdout)["run_dir"]


@pytest.fixture(scope="session")
def lams(loco_store, mani_store, tmp_path_factory):
    root = tmp_path_factory.mktemp("vla_lams")
    return {"loco": _tiny_lam(root, "loco", loco_store), "mani": _tiny_lam(root, "mani", mani_store)}


# ----------------------------------------------------------------- demonstrations, a pretrained VLA, a finetune run
FT = ["--batch-size", "8", "--val-every", "5", "--threads", "1", "--decoder-width", "32", "--chunk", "3"]


@pytest.fixture(scope="session")
def demo_store(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("demos")
    p = run_cli_here("collect-ego", "--synthetic", "teleop", "--task", "cart-pushing", "--episodes", "3",
                     "--size", "64", "--workers", "1", "--seed", "5", "--runs-root", str(root), "--json",
                     "--quiet")  # fmt: skip
    assert p.returncode == 0, p.stderr
    return Path(json.loads(p.stdout)["store"])


@pytest.fixture(scope="session")
def vla_run(lams, loco_store, mani_store, tmp_path_factory) -> str:
    root = tmp_path_factory.mktemp("vla")
    p = run_cli_here("pretrain-vla", "--lam-loco", lams["loco"], "--lam-mani", lams["mani"], "--data",
                     str(loco_store), str(mani_store), "--steps", "3", "--width", "32", "--depth", "1", "--heads",
                     "2", "--batch-size", "8", "--no-language-only", "--threads", "1", "--runs-root", str(root),
                     "--json", "--quiet")  # fmt: skip
    assert p.returncode == 0, p.stderr
    return json.loads(p.stdout)["run_dir"]


def finetune_run(root: Path, *args: str) -> dict:
    p = run_cli_here("finetune", *args, "--steps", "8", *FT, "--runs-root", str(root), "--json", "--quiet")
    assert p.returncode == 0, p.stderr
    return json.loads(p.stdout)


@pytest.fixture(scope="session")
def lora_run(vla_run, demo_store, tmp_path_factory) -> dict:
    return finetune_run(tmp_path_factory.mktemp("ft"), "--vla", vla_run, "--data", str(demo_store))
