"""The `collect-ego` stage: video files, a camera, the synthetic generators or AgiBot World into a clip store.

Run directory::

    store/              the clip store (index.h5 + segments/, docs/data.md)
    contact_sheet.png   one row of frames per primitive
    ingest.json         per input: status (ingested | skipped | failed), clips, frames, reason
    summary.json        the store's summary (clips, frames, hours, primitives, sources)
"""

from __future__ import annotations

import concurrent.futures as cf
import hashlib
import json
import multiprocessing as mp
import os
from collections.abc import Mapping
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from wbvla_cli.contracts import FLAG_AXES
from wbvla_cli.data import egomotion as E
from wbvla_cli.data import generators
from wbvla_cli.data import primitives as P
from wbvla_cli.data.ingest import IngestOptions, IngestResult, capture_camera, ingest_video
from wbvla_cli.data.store import ClipInfo, ClipStore, SegmentData, SourceRecord, StoreWriter
from wbvla_cli.errors import ConfigError
from wbvla_cli.stage import Context, Result, Stage

STORE_DIR = "store"


@dataclass(frozen=True)
class CollectConfig:
    mode: str = "synthetic"  # video | camera | synthetic | agibot
    videos: tuple[str, ...] = ()
    camera: int | None = None
    duration_s: float = 10.0
    synthetic: str = "loco"  # loco | mani | teleop
    clips: int = 64  # synthetic clips; teleop: episodes
    task: str | None = None  # teleop: the task suite's task, its variant and the locomotion executor
    variant: str = "default"
    executor: str = "kinematic"
    arm_noise: float = 0.0  # teleop: std (rad) of arm-target noise executed but not recorded (DART)
    loco_noise: float = (
        0.0  # teleop: chance per 0.8 s of a walk of a wrong flag executed, not recorded (DART)
    )
    loco_noise_axes: tuple[str, ...] = FLAG_AXES  # teleop: the flags --loco-noise may push
    dagger: str | None = None  # teleop: a finetune run that drives while the operator labels (DAgger)
    dagger_beta: float = 0.5  # teleop with dagger: the share of blocks the operator drives
    dagger_block_s: float = 2.0  # teleop with dagger: one driver's block, s
    agibot: str | None = None
    fps: float = 0.0  # 0: every source frame (synthetic: the generator's 15 fps)
    size: int = 128
    labels: str | None = None
    intrinsics: tuple[float, float, float, float] | None = None
    camera_pitch_deg: float = 20.0
    fovy_deg: float = 60.0
    val_fraction: float = 0.1
    clip_seconds: float | None = None  # synthetic clip length (loco 3 s, mani 4 s)
    primitives: tuple[str, ...] = P.LOCOMOTION
    robot: str = "x2"
    workers: int = 0  # synthetic generation processes (0: one per CPU, at most 4)
    seed: int = 0

    def validate(self) -> None:
        if self.mode not in ("video", "camera", "synthetic", "agibot"):
            raise ConfigError(f"unknown mode {self.mode!r}")
        if self.mode == "video" and not self.videos:
            raise ConfigError("give at least one --video")
        if self.mode == "synthetic" and self.synthetic not in ("loco", "mani", "teleop"):
            raise ConfigError(f"--synthetic must be loco, mani or teleop (got {self.synthetic!r})")
        if self.mode == "synthetic" and self.synthetic == "teleop" and not self.task:
            raise ConfigError(
                "--synthetic teleop needs --task NAME (see wbvla eval-sim --help for the tasks)"
            )
        if self.clips < 1:
            raise ConfigError(f"--{'episodes' if self.synthetic == 'teleop' else 'clips'} must be at least 1")
        if not 0.0 <= self.arm_noise <= 0.5:
            raise ConfigError(f"--arm-noise must lie in [0, 0.5] rad (got {self.arm_noise})")
        if not 0.0 <= self.loco_noise <= 1.0:
            raise ConfigError(f"--loco-noise must lie in [0, 1] (got {self.loco_noise})")
        bad = sorted(set(self.loco_noise_axes) - set(FLAG_AXES))
        if bad or not self.loco_noise_axes:
            raise ConfigError(f"--loco-noise-axis must be x, y or yaw (got {', '.join(bad) or 'none'})")
        if not 0.0 <= self.dagger_beta <= 1.0:
            raise ConfigError(f"--dagger-beta must lie in [0, 1] (got {self.dagger_beta})")
        if not 0.0 < self.dagger_block_s <= 60.0:
            raise ConfigError(f"--dagger-block must lie in (0, 60] s (got {self.dagger_block_s})")
        if self.fps < 0:
            raise ConfigError("--fps must be >= 0 (0 keeps every frame)")
        if self.size < 0 or (0 < self.size < 16) or self.size > 2048:
            raise ConfigError("--size must be 0 (keep) or in [16, 2048]")
        if self.mode != "video" and self.size == 0:
            raise ConfigError("--size 0 (keep the source resolution) works with --video only")
        if not 0.0 <= self.val_fraction < 1.0:
            raise ConfigError("--val-fraction must be in [0, 1)")
        if self.duration_s <= 0:
            raise ConfigError("--duration must be positive")
        if self.workers < 0:
            raise ConfigError("--workers must be >= 0")
        for p in self.primitives:
            P.normalize(p)

    def label_config(self) -> E.LabelConfig:
        return E.LabelConfig(camera_pitch_deg=self.camera_pitch_deg, fovy_deg=self.fovy_deg)

    def ingest_options(self) -> IngestOptions:
        return IngestOptions(
            fps=self.fps, size=self.size, intrinsics=self.intrinsics, label=self.label_config()
        )

    @property
    def domain(self) -> str:
        if self.mode == "synthetic":
            return generators.get(self.synthetic).domain
        return "mani" if self.mode == "agibot" else "loco"


# ----------------------------------------------------------------------- synthetic generation (workers)
_GEN: Any = None


def _worker_init(generator: str, cfg_d: dict, seed: int) -> None:
    global _GEN
    os.environ.setdefault("MUJOCO_GL", "egl")
    _GEN = generators.build(generator, cfg_d, seed)


def _worker_clips(indices: list[int]) -> list[tuple[int, SegmentData]]:
    return [(i, _GEN.clip(i)) for i in indices]


def synth_config(cfg: CollectConfig) -> tuple[str, dict]:
    return cfg.synthetic, generators.get(cfg.synthetic).settings(cfg)


def _synth_key(kind: str, cfg_d: dict, seed: int, index: int) -> str:
    h = hashlib.sha256(json.dumps(cfg_d, sort_keys=True, default=list).encode()).hexdigest()[:10]
    return f"synthetic-{kind}:{h}:seed={seed}:index={index}"


def _commit_synthetic(
    writer: StoreWriter, kind: str, cfg_d: dict, seed: int, index: int, data: SegmentData
) -> int:
    key = _synth_key(kind, cfg_d, seed, index)
    seg = f"syn-{kind}-{key.split(':')[1]}-s{seed}-{index:06d}"
    writer.add_segment(seg, data)
    a = data.attrs
    n = len(data.frames)
    intr = tuple(a["intrinsics"]) if a.get("intrinsics") else None
    clip = ClipInfo(
        clip_id=f"syn-{kind}-{a['task']}-s{seed}-{index:06d}"
        if kind == "teleop"
        else f"syn-{kind}-s{seed}-{index:06d}",
        segment=seg,
        start=0,
        length=n,
        fps=float(a["fps"]),
        primitive=a["primitive"],
        confidence=1.0,
        t_start=0.0,
        t_end=n / float(a["fps"]),
        domain=a.get("domain") or ("mani" if kind == "mani" else "loco"),
        instruction=a.get("instruction", ""),
        source_kind="synthetic",
        source=a["generator"],
        seed=seed * 1_000_000 + index,
        has_arm_joints="arm_joints" in data.per_frame,
        has_camera_pose="camera_pose" in data.per_frame,
        intrinsics=intr,  # type: ignore[arg-type]
    )
    writer.commit(SourceRecord(key, a["generator"], seg, n), [clip])
    return n


def generate_synthetic(writer: StoreWriter, cfg: CollectConfig, progress=None) -> list[IngestResult]:
    kind, cfg_d = synth_config(cfg)
    todo = [i for i in range(cfg.clips) if not writer.has_source(_synth_key(kind, cfg_d, cfg.seed, i))]
    skipped = cfg.clips - len(todo)
    if progress is not None and skipped:
        progress(skipped)
    results: list[IngestResult] = []
    if skipped:
        results.append(
            IngestResult(
                path=f"synthetic-{kind}", status="skipped", clips=skipped, reason="already in the store"
            )
        )
    if not todo:
        return results
    workers = cfg.workers or min(4, os.cpu_count() or 1)
    workers = max(1, min(workers, len(todo)))
    per = 8  # consecutive clips share a room (its model and renderer)
    chunks = [todo[i : i + per] for i in range(0, len(todo), per)]
    frames = 0
    generator = generators.get(kind).generator
    if workers == 1:
        _worker_init(generator, cfg_d, cfg.seed)
        for ch in chunks:
            for i, data in _worker_clips(ch):
                frames += _commit_synthetic(writer, kind, cfg_d, cfg.seed, i, data)
                if progress is not None:
                    progress(1)
    else:
        # spawn, not fork: a parent that already holds a GL context or threads would hang forked workers
        ctx = mp.get_context("spawn")
        with cf.ProcessPoolExecutor(
            workers, mp_context=ctx, initializer=_worker_init, initargs=(generator, cfg_d, cfg.seed)
        ) as ex:
            for fut in [ex.submit(_worker_clips, ch) for ch in chunks]:
                for i, data in fut.result():
                    frames += _commit_synthetic(writer, kind, cfg_d, cfg.seed, i, data)
                    if progress is not None:
                        progress(1)
    results.append(IngestResult(path=f"synthetic-{kind}", status="ingested", clips=len(todo), frames=frames))
    return results


# ----------------------------------------------------------------------- the stage
def check(cfg: CollectConfig) -> None:
    """Everything that can be checked before a run directory exists."""
    if cfg.labels:
        from wbvla_cli.data.labels import read_labels

        read_labels(cfg.labels)
    if cfg.mode == "camera":
        import cv2

        cap = cv2.VideoCapture(int(cfg.camera or 0))
        ok = cap.isOpened()
        cap.release()
        if not ok:
            raise ConfigError(f"camera {cfg.camera} cannot be opened (no such device, or it is in use)")
    if cfg.mode == "agibot":
        from wbvla_cli.data.agibot import find_episodes

        if not cfg.agibot or not Path(cfg.agibot).is_dir():
            raise ConfigError(f"AgiBot World root not found: {cfg.agibot}")
        find_episodes(cfg.agibot)
    if cfg.mode == "video":
        from wbvla_cli.data.video import find_videos

        for v in cfg.videos:
            if not Path(v).exists():
                raise ConfigError(f"video not found: {v}")
        if not find_videos(list(cfg.videos)):
            raise ConfigError(f"no video files found in {', '.join(cfg.videos)}")
    if cfg.mode == "synthetic":
        source = generators.get(cfg.synthetic)
        if source.check is not None:
            source.check(cfg)


@dataclass
class CollectOutcome:
    results: list[IngestResult] = field(default_factory=list)

    @property
    def failed(self) -> list[str]:
        return [r.path for r in self.results if r.status == "failed"]


def run_collect(run, cfg: CollectConfig, ui) -> tuple[dict, CollectOutcome]:
    store_path = run.path / STORE_DIR
    writer = _open_writer(store_path, cfg)
    out = CollectOutcome()
    opts = cfg.ingest_options()
    if cfg.mode == "synthetic":
        what = generators.get(cfg.synthetic).label.format(**asdict(cfg))
        with ui.progress(what, cfg.clips) as adv:
            out.results += generate_synthetic(writer, cfg, adv)
    elif cfg.mode == "video":
        from wbvla_cli.data.labels import read_labels, rows_for
        from wbvla_cli.data.video import find_videos, open_video

        rows = read_labels(cfg.labels) if cfg.labels else []
        videos = find_videos(list(cfg.videos))
        total = 0
        for v in videos:
            try:
                cap, probe = open_video(v)
                cap.release()
                total += probe.declared_frames
            except Exception:
                pass
        with ui.progress("decoding", max(total, 1)) as adv:
            for v in videos:
                r = ingest_video(writer, v, opts, rows_for(rows, v) if rows else None, adv)
                out.results.append(r)
                if r.status == "failed":
                    ui.info(f"[yellow]skipped[/yellow] {r.reason}")
    elif cfg.mode == "camera":
        n = int(cfg.duration_s * 30)
        with ui.progress(f"camera {cfg.camera}", n) as adv:
            out.results.append(capture_camera(writer, int(cfg.camera or 0), cfg.duration_s, opts, adv))
    elif cfg.mode == "agibot":
        from wbvla_cli.data.agibot import find_episodes, import_episode

        eps = find_episodes(cfg.agibot or "")
        with ui.progress("AgiBot episodes", len(eps)) as adv:
            for ep in eps:
                r = import_episode(writer, ep, opts)
                out.results.append(r)
                adv(1)
    writer.ensure_val()
    with ClipStore(store_path) as store:
        summary = store.summary()
        contact_sheet(store, run.path / "contact_sheet.png")
        if cfg.mode == "synthetic":
            summarise = generators.get(cfg.synthetic).summarise
            if summarise is not None:
                summary.update(summarise(run, store))
    run.write_json("ingest.json", [asdict(r) for r in out.results])
    run.write_json("summary.json", summary)
    return summary, out


def _open_writer(store_path: Path, cfg: CollectConfig) -> StoreWriter:
    if cfg.size > 0:
        return StoreWriter(store_path, cfg.size, cfg.size, cfg.val_fraction)
    # --size 0 keeps the source resolution: the first video sets it
    from wbvla_cli.data.video import find_videos, open_video

    for v in find_videos(list(cfg.videos)):
        try:
            cap, probe = open_video(v)
            cap.release()
            return StoreWriter(store_path, probe.height, probe.width, cfg.val_fraction)
        except Exception:
            continue
    raise ConfigError("--size 0 keeps the source resolution, but no input video can be opened")


# ----------------------------------------------------------------------- inspection
def contact_sheet(store: ClipStore, path: Path, per_row: int = 6) -> Path | None:
    """One row per primitive: frames evenly spaced through that primitive's most confident clip."""
    import cv2

    from wbvla_cli import fsutil

    rows, names = [], []
    for prim in P.PRIMITIVES + tuple(sorted({c.primitive for c in store.clips} - set(P.PRIMITIVES))):
        ids = [i for i, c in enumerate(store.clips) if c.primitive == prim]
        if not ids:
            continue
        best = max(ids, key=lambda i: (store.clips[i].confidence, store.clips[i].length))
        c = store.clips[best]
        t = np.linspace(0, c.length - 1, per_row).round().astype(int)
        frames = [store.frame(best, int(k)) for k in t]
        rows.append(np.concatenate(frames, axis=1))
        names.append(f"{prim} ({sum(1 for _ in ids)} clips)")
    if not rows:
        return None
    h, w = store.height, store.width
    label_w = 170
    sheet = np.full((len(rows) * (h + 4), label_w + per_row * w, 3), 255, dtype=np.uint8)
    for k, (row, name) in enumerate(zip(rows, names, strict=True)):
        y = k * (h + 4)
        sheet[y : y + h, label_w : label_w + row.shape[1]] = row
        cv2.putText(
            sheet, name, (6, y + h // 2 + 5), cv2.FONT_HERSHEY_SIMPLEX, 0.42, (20, 20, 20), 1, cv2.LINE_AA
        )
    with fsutil.atomic_path(path) as tmp:
        ok, buf = cv2.imencode(".png", cv2.cvtColor(sheet, cv2.COLOR_RGB2BGR))
        tmp.write_bytes(buf.tobytes())
    return path


def inspect_table(store: ClipStore):
    from rich.table import Table

    table = Table(title=f"clip store {store.path} ({store.width}x{store.height})")
    for col in ("primitive", "clips", "frames", "minutes", "mean confidence", "train/val"):
        table.add_column(col, justify="left" if col == "primitive" else "right")
    by: dict[str, list[ClipInfo]] = {}
    for c in store.clips:
        by.setdefault(c.primitive, []).append(c)
    order = [p for p in P.PRIMITIVES if p in by] + sorted(set(by) - set(P.PRIMITIVES))
    for p in order:
        cs = by[p]
        table.add_row(
            p,
            str(len(cs)),
            str(sum(c.length for c in cs)),
            f"{sum(c.seconds for c in cs) / 60:.2f}",
            f"{np.mean([c.confidence for c in cs]):.2f}",
            f"{sum(c.split == 'train' for c in cs)}/{sum(c.split == 'val' for c in cs)}",
        )
    return table


# ----------------------------------------------------------------------- the stage contract
class CollectStage(Stage[CollectConfig]):
    """``wbvla collect-ego``: video files, a camera, a synthetic source or AgiBot World into a clip store."""

    name = "collect-ego"
    config = CollectConfig

    def overrides(self, given: Mapping[str, Any]) -> dict[str, Any]:
        g = dict(given)
        episodes, clips = g.pop("episodes", None), g.get("clips")
        g.pop("inspect", None)
        g.pop("out", None)
        synthetic = g.get("synthetic")
        sources = [g.get("videos"), g.get("camera"), synthetic, g.get("agibot")]
        if sum(x is not None for x in sources) > 1:
            raise ConfigError("give one of --video, --camera, --synthetic or --agibot")
        mode = next((m for m, x in zip(("video", "camera", "synthetic", "agibot"), sources, strict=True)
                     if x is not None), None)  # fmt: skip
        if episodes is not None and clips is not None:
            raise ConfigError("give --episodes (teleop) or --clips (loco, mani), not both")
        teleop_keys = ("task", "variant", "executor", "arm_noise", "loco_noise", "loco_noise_axes", "dagger",
                       "dagger_beta", "dagger_block_s")  # fmt: skip
        teleop_only = [g.get(k) for k in teleop_keys] + [episodes]
        if synthetic != "teleop" and any(x is not None for x in teleop_only):
            raise ConfigError(
                "--task, --episodes, --variant, --executor, --arm-noise, --loco-noise* and --dagger* go with --synthetic teleop"
            )
        if g.get("dagger") is None and (
            g.get("dagger_beta") is not None or g.get("dagger_block_s") is not None
        ):
            raise ConfigError(
                "--dagger-beta and --dagger-block go with --dagger RUN (the learner that drives)"
            )
        g["mode"] = mode
        g["clips"] = (
            episodes if episodes is not None else (50 if synthetic == "teleop" and clips is None else clips)
        )
        return g

    def default_name(self, cfg: CollectConfig) -> str:
        if cfg.mode != "synthetic":
            return cfg.mode
        return f"teleop-{cfg.task}" if cfg.synthetic == "teleop" else f"synthetic-{cfg.synthetic}"

    def kind(self, cfg: CollectConfig) -> str | None:
        return cfg.domain

    def check(self, cfg: CollectConfig) -> None:
        check(cfg)

    def run(self, run, cfg: CollectConfig, ctx: Context) -> Result:
        summary, outcome = run_collect(run, cfg, ctx.ui)
        failed = outcome.failed
        out = {"store": str(run.path / STORE_DIR), "clips": summary["clips"], "frames": summary["frames"],
               "failed": failed, **({"episodes": summary["episodes"]} if "episodes" in summary else {})}  # fmt: skip
        msg = f"{summary['clips']} clips, {summary['frames']} frames" + (
            f", [red]{len(failed)} failed[/red]" if failed else ""
        )
        errors = [r.reason for r in outcome.results if r.status == "failed"]
        return Result(summary={**summary, "failed": failed}, json=out, message=msg, errors=errors,
                      exit_code=3 if failed else 0)  # fmt: skip
