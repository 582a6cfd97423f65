"""Run directories: the versioned artifact every stage writes, and the input every later stage reads.

Layout of ``<runs-root>/<stage>/<YYYYmmdd-HHMMSS>-<name>/``::

    config.json      the fully resolved stage config (what --resume reuses)
    manifest.json    schema version, package version, git commit, argv, host, times, inputs, outputs
    metrics.jsonl    one JSON object per logged step ({"step": int, ...})
    checkpoints/     ckpt-<step>.safetensors + ckpt-<step>.json, and ``latest`` naming the newest
    ...              the stage's own artifacts
    COMPLETE         written last; a run without it is incomplete and is refused as an input

Every file is written atomically (temporary name, then rename).
"""

from __future__ import annotations

import datetime as _dt
import json
import os
import platform
import re
import socket
import subprocess
import sys
from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from wbvla_cli import __version__, fsutil
from wbvla_cli.errors import RunError

SCHEMA_VERSION = 1
COMPLETE_MARKER = "COMPLETE"
MANIFEST = "manifest.json"
CONFIG = "config.json"
METRICS = "metrics.jsonl"
CHECKPOINTS = "checkpoints"
_NAME_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$")
_RESERVED = {MANIFEST, COMPLETE_MARKER}


def portable_argv(argv: list[str]) -> list[str]:
    """The command line as recorded: the program by name (``wbvla``), not by where it is installed, so that a
    manifest says how a run was made without naming the machine's paths."""
    out = [str(a) for a in argv]
    if out:
        prog = Path(out[0])
        out[0] = "wbvla" if prog.name in ("__main__.py", "wbvla") else prog.name
    return out


def _now() -> str:
    return _dt.datetime.now(_dt.timezone.utc).astimezone().isoformat(timespec="seconds")


def git_commit() -> str | None:
    """The commit of the wbvla source tree, when it is a git checkout."""
    src = Path(__file__).resolve().parent
    try:
        out = subprocess.run(
            ["git", "-C", str(src), "rev-parse", "HEAD"],
            capture_output=True,
            text=True,
            timeout=5,
            check=False,
        )
    except (OSError, subprocess.SubprocessError):
        return None
    commit = out.stdout.strip()
    if out.returncode != 0 or not commit:
        return None
    dirty = subprocess.run(
        ["git", "-C", str(src), "status", "--porcelain", "--untracked-files=no", "."],
        capture_output=True,
        text=True,
        timeout=5,
        check=False,
    )
    return commit + ("-dirty" if dirty.stdout.strip() else "")


def host_info() -> dict[str, Any]:
    info: dict[str, Any] = {
        "hostname": socket.gethostname(),
        "platform": platform.platform(),
        "python": platform.python_version(),
        "cpus": os.cpu_count(),
    }
    for mod in ("mujoco", "torch", "numpy"):
        m = sys.modules.get(mod)
        if m is not None:
            info[mod] = getattr(m, "__version__", None)
    return info


def validate_name(name: str) -> str:
    if not _NAME_RE.match(name):
        raise RunError(f"bad run name {name!r}: use letters, digits, '_', '-', '.' (at most 64)")
    return name


@dataclass
class Checkpoint:
    step: int
    tensors: dict[str, np.ndarray]
    state: dict[str, Any]
    path: Path


class Run:
    """A run directory being written by the current process."""

    def __init__(self, path: Path, manifest: dict[str, Any], config: dict[str, Any]):
        self.path = path
        self.manifest = manifest
        self.config = config

    # ---------------------------------------------------------------- creation
    @classmethod
    def create(
        cls,
        runs_root: str | os.PathLike[str],
        stage: str,
        name: str,
        config: Mapping[str, Any],
        *,
        kind: str | None = None,
        argv: list[str] | None = None,
        inputs: list[dict[str, Any]] | None = None,
    ) -> Run:
        """Create a new run directory; an existing directory is never reused or overwritten."""
        validate_name(name)
        root = Path(runs_root) / stage
        try:
            root.mkdir(parents=True, exist_ok=True)
        except OSError as e:
            raise RunError(f"cannot create runs root {root}: {e.strerror}") from None
        stamp = _dt.datetime.now().strftime("%Y%m%d-%H%M%S")
        base = f"{stamp}-{name}"
        for i in range(1000):
            path = root / (base if i == 0 else f"{base}-{i}")
            try:
                path.mkdir()
                break
            except FileExistsError:
                continue
        else:  # pragma: no cover - a thousand runs in one second
            raise RunError(f"cannot find a free run directory name under {root}")
        manifest = {
            "schema_version": SCHEMA_VERSION,
            "stage": stage,
            "kind": kind,
            "name": name,
            "package": "wbvla",
            "package_version": __version__,
            "git_commit": git_commit(),
            "argv": portable_argv(sys.argv if argv is None else argv),
            "host": host_info(),
            "start_time": _now(),
            "end_time": None,
            "status": "running",
            "resumes": [],
            "inputs": list(inputs or []),
            "outputs": [],
            "summary": {},
        }
        run = cls(path, manifest, dict(config))
        fsutil.write_json(path / CONFIG, run.config)
        run._write_manifest()
        (path / CHECKPOINTS).mkdir()
        return run

    @staticmethod
    def resumable(run_dir: str | os.PathLike[str], stage: str) -> RunInfo:
        """The run at ``run_dir`` if it is an incomplete run of ``stage``; else a one-line RunError."""
        info = RunInfo.load(run_dir, require_complete=False)
        if info.stage != stage:
            raise RunError(f"cannot resume {info.path}: it is a '{info.stage}' run, not '{stage}'")
        if info.complete:
            raise RunError(f"cannot resume {info.path}: the run is already complete")
        return info

    @classmethod
    def resume(cls, run_dir: str | os.PathLike[str], stage: str, argv: list[str] | None = None) -> Run:
        """Reopen an incomplete run of ``stage`` to continue it from its last checkpoint."""
        info = cls.resumable(run_dir, stage)
        manifest = dict(info.manifest)
        manifest.setdefault("resumes", []).append(
            {"time": _now(), "argv": portable_argv(sys.argv if argv is None else argv)}
        )
        manifest["status"] = "running"
        run = cls(info.path, manifest, info.config)
        run._write_manifest()
        (run.path / CHECKPOINTS).mkdir(exist_ok=True)
        return run

    # ------------------------------------------------------------------ files
    def _write_manifest(self) -> None:
        fsutil.write_json(self.path / MANIFEST, self.manifest)

    def file(self, rel: str) -> Path:
        return self.path / rel

    @contextmanager
    def artifact(self, rel: str) -> Iterator[Path]:
        """Yield a temporary path to write ``rel`` into; it appears under its name only when complete."""
        if rel in _RESERVED or rel == CONFIG:
            raise ValueError(f"{rel} is managed by the run itself")
        with fsutil.atomic_path(self.path / rel) as tmp:
            yield tmp

    @contextmanager
    def artifact_dir(self, rel: str) -> Iterator[Path]:
        """Yield a temporary directory to fill for ``rel``; it appears under its name only when complete."""
        with fsutil.atomic_dir(self.path / rel) as tmp:
            yield tmp

    def write_json(self, rel: str, obj: Any) -> Path:
        with self.artifact(rel) as tmp:
            tmp.write_text(json.dumps(obj, indent=2, default=fsutil._json_default) + "\n")
        return self.path / rel

    def add_input(self, entry: dict[str, Any]) -> None:
        self.manifest["inputs"].append(entry)
        self._write_manifest()

    # ---------------------------------------------------------------- metrics
    def log_metrics(self, step: int, **values: Any) -> None:
        """Append one line to metrics.jsonl (a torn last line is skipped by readers)."""
        line = json.dumps({"step": int(step), **values}, default=fsutil._json_default)
        with open(self.path / METRICS, "a", encoding="utf-8") as fh:
            fh.write(line + "\n")
            fh.flush()

    def read_metrics(self) -> list[dict[str, Any]]:
        return read_metrics(self.path)

    def truncate_metrics(self, after_step: int) -> None:
        """Drop metric lines logged after ``after_step`` (they belong to work a resume redoes)."""
        kept = [m for m in self.read_metrics() if m.get("step", 0) <= after_step]
        fsutil.write_text(self.path / METRICS, "".join(json.dumps(m) + "\n" for m in kept))

    # ------------------------------------------------------------ checkpoints
    def save_checkpoint(
        self, step: int, tensors: Mapping[str, Any], state: Mapping[str, Any], keep: int = 3
    ) -> Path:
        """Write weights (safetensors) and JSON training state, then move the ``latest`` pointer."""
        ckdir = self.path / CHECKPOINTS
        stem = f"ckpt-{int(step):08d}"
        save_tensors(ckdir / f"{stem}.safetensors", tensors)
        fsutil.write_json(ckdir / f"{stem}.json", {"step": int(step), **dict(state)})
        fsutil.write_text(ckdir / "latest", stem + "\n")
        old = sorted(p for p in ckdir.glob("ckpt-*.json"))[:-keep] if keep > 0 else []
        for p in old:
            p.unlink(missing_ok=True)
            p.with_suffix(".safetensors").unlink(missing_ok=True)
        return ckdir / f"{stem}.safetensors"

    def latest_checkpoint(self) -> Checkpoint | None:
        return latest_checkpoint(self.path)

    # ----------------------------------------------------------------- finish
    def finish(self, summary: Mapping[str, Any] | None = None) -> None:
        """Hash every output, finalise the manifest and write the completion marker last."""
        outputs = []
        for p in sorted(self.path.rglob("*")):
            rel = p.relative_to(self.path).as_posix()
            if (
                not p.is_file()
                or rel in _RESERVED
                or any(part.startswith(fsutil.TMP_PREFIX) for part in p.relative_to(self.path).parts)
            ):
                continue
            outputs.append({"path": rel, "sha256": fsutil.sha256_file(p), "bytes": p.stat().st_size})
        self.manifest["outputs"] = outputs
        self.manifest["summary"] = dict(summary or {})
        self.manifest["end_time"] = _now()
        self.manifest["status"] = "complete"
        self._write_manifest()
        fsutil.write_json(
            self.path / COMPLETE_MARKER,
            {
                "end_time": self.manifest["end_time"],
                "manifest_sha256": fsutil.sha256_file(self.path / MANIFEST),
            },
        )


# -------------------------------------------------------------------- reading
@dataclass
class RunInfo:
    """A run directory opened for reading (a parent of a later stage, or one being resumed)."""

    path: Path
    manifest: dict[str, Any]
    config: dict[str, Any]
    complete: bool

    @property
    def stage(self) -> str:
        return str(self.manifest.get("stage"))

    @property
    def kind(self) -> str | None:
        return self.manifest.get("kind")

    @classmethod
    def load(cls, run_dir: str | os.PathLike[str], require_complete: bool = True) -> RunInfo:
        path = Path(run_dir)
        if not path.is_dir():
            raise RunError(f"run directory not found: {path}")
        try:
            manifest = json.loads((path / MANIFEST).read_text())
            config = json.loads((path / CONFIG).read_text())
        except FileNotFoundError:
            raise RunError(f"not a wbvla run directory (no {MANIFEST} or {CONFIG}): {path}") from None
        except (json.JSONDecodeError, UnicodeDecodeError) as e:
            raise RunError(f"corrupt run metadata in {path}: {e}") from None
        if not isinstance(manifest, dict) or manifest.get("schema_version") != SCHEMA_VERSION:
            raise RunError(
                f"run {path} has manifest schema {manifest.get('schema_version') if isinstance(manifest, dict) else '?'}"
                f", this wbvla reads schema {SCHEMA_VERSION}"
            )
        complete = (path / COMPLETE_MARKER).is_file()
        if require_complete and not complete:
            raise RunError(
                f"run {path} is incomplete (no {COMPLETE_MARKER} marker): it was interrupted or is still running;"
                " continue it with --resume"
            )
        return cls(path, manifest, config, complete)

    def artifact(self, rel: str, verify: bool = True) -> Path:
        """Path of an output, checked against the sha256 the manifest recorded."""
        p = self.path / rel
        entry = next((o for o in self.manifest.get("outputs", []) if o["path"] == rel), None)
        if entry is None or not p.is_file():
            raise RunError(f"run {self.path} has no output {rel}")
        if verify and fsutil.sha256_file(p) != entry["sha256"]:
            raise RunError(f"{p} does not match the sha256 in its run's manifest (modified or corrupt)")
        return p

    def as_input(self) -> dict[str, Any]:
        """Manifest entry for a later stage that reads this run."""
        return {
            "run": str(self.path),
            "stage": self.stage,
            "kind": self.kind,
            "manifest_sha256": fsutil.sha256_file(self.path / MANIFEST),
        }


def open_parent(
    run_dir: str | os.PathLike[str], stage: str, kind: str | tuple[str, ...] | None = None
) -> RunInfo:
    """Open a complete run of ``stage`` (and ``kind``) as an input, or raise a one-line RunError."""
    info = RunInfo.load(run_dir)
    if info.stage != stage:
        raise RunError(f"{info.path} is a '{info.stage}' run; expected a '{stage}' run")
    kinds = (kind,) if isinstance(kind, str) else kind
    if kinds is not None and info.kind not in kinds:
        raise RunError(
            f"{info.path} is a '{stage}' run of kind '{info.kind}'; expected kind {' or '.join(kinds)}"
        )
    return info


def read_metrics(run_dir: str | os.PathLike[str]) -> list[dict[str, Any]]:
    p = Path(run_dir) / METRICS
    if not p.exists():
        return []
    out = []
    for line in p.read_text(encoding="utf-8").splitlines():
        try:
            out.append(json.loads(line))
        except json.JSONDecodeError:
            continue  # a line torn by a killed process
    return out


def save_tensors(path: Path, tensors: Mapping[str, Any]) -> None:
    """Write a dict of numpy arrays or torch tensors as safetensors, atomically."""
    torch_mode = any(type(v).__module__.startswith("torch") for v in tensors.values())
    if torch_mode:
        import torch
        from safetensors.torch import save_file as save_torch

        tt, seen = {}, set()
        for k, v in tensors.items():
            t = (
                (v if isinstance(v, torch.Tensor) else torch.as_tensor(np.asarray(v)))
                .detach()
                .cpu()
                .contiguous()
            )
            ptr = t.untyped_storage().data_ptr()
            if ptr in seen and t.numel():  # tied weights (an LM head sharing the embedding): one copy each
                t = t.clone()
            seen.add(ptr)
            tt[k] = t
        with fsutil.atomic_path(path) as tmp:
            save_torch(tt, str(tmp))
        return
    from safetensors.numpy import save_file

    arrays = {k: np.ascontiguousarray(np.asarray(v)) for k, v in tensors.items()}
    with fsutil.atomic_path(path) as tmp:
        save_file(arrays, str(tmp))


def latest_checkpoint(run_dir: str | os.PathLike[str]) -> Checkpoint | None:
    ckdir = Path(run_dir) / CHECKPOINTS
    pointer = ckdir / "latest"
    if not pointer.is_file():
        return None
    stem = pointer.read_text().strip()
    from safetensors.numpy import load_file

    try:
        tensors = load_file(str(ckdir / f"{stem}.safetensors"))
        state = json.loads((ckdir / f"{stem}.json").read_text())
    except Exception as e:  # OSError, JSONDecodeError, or safetensors' own error types
        raise RunError(f"checkpoint {ckdir / stem} cannot be read: {e}") from None
    return Checkpoint(
        step=int(state.get("step", 0)), tensors=tensors, state=state, path=ckdir / f"{stem}.safetensors"
    )
