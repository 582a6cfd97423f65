"""Ingestion speed against OpenCV's decode-only speed on one video, and synthetic generation speed.

    python benchmarks/ingest.py --json [--video PATH] [--clips N]

Without --video, a 12 s 1280x720 H.264 video of the synthetic rig, with sensor-like noise, is written
to a temporary directory (--width/--height change it).
Ingestion is the whole `collect-ego --video` path at its defaults (--fps 0, --size 128, automatic
labelling, sha256, HDF5 writes); decode-only is a bare `cv2.VideoCapture.read` loop over the same file,
measured in the same run (the best of two passes). Target: ingest_over_decode >= 0.7. Synthetic
generation (loco and mani, 128x128, clips written to a store) is reported in frames/s; target >= 100.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np  # noqa: E402


def make_video(path: Path, seconds: float = 12.0, width: int = 1280, height: int = 720) -> Path:
    """Synthetic rig footage at a camera's resolution, with sensor-like noise (flat renders would
    compress, and so decode, far more easily than real footage does)."""
    import cv2

    from wbvla_cli.data.synth_loco import LocoGenerator, LocoSynthConfig
    from wbvla_cli.sim.video import write_mp4

    g = LocoGenerator(LocoSynthConfig(size=360, fps=30.0, clip_seconds=2.0), seed=99)
    frames = np.concatenate([g.clip(i).frames for i in range(int(seconds / 2))])
    g.close()
    rng = np.random.default_rng(0)
    out = np.empty((len(frames), height, width, 3), dtype=np.uint8)
    for i, f in enumerate(frames):
        big = cv2.resize(f, (width, height), interpolation=cv2.INTER_LINEAR).astype(np.int16)
        out[i] = np.clip(big + rng.normal(0, 3.0, big.shape), 0, 255).astype(np.uint8)
    write_mp4(path, out, 30.0)
    return path


def decode_fps(path: Path) -> tuple[float, int]:
    from wbvla_cli.data.video import decode_only

    t = time.perf_counter()
    n = decode_only(path)
    return n / (time.perf_counter() - t), n


def ingest_fps(path: Path, root: Path) -> tuple[float, int, int]:
    from wbvla_cli.data.ingest import IngestOptions, ingest_video
    from wbvla_cli.data.store import StoreWriter

    w = StoreWriter(root, 128, 128)
    t = time.perf_counter()
    res = ingest_video(w, path, IngestOptions())
    dt = time.perf_counter() - t
    if res.status != "ingested":
        raise SystemExit(f"error: ingestion failed: {res.reason}")
    return res.decoded / dt, res.decoded, res.clips


def synthetic_fps(kind: str, clips: int, workers: int, root: Path) -> float:
    from wbvla_cli.data.collect import CollectConfig, generate_synthetic
    from wbvla_cli.data.store import StoreWriter

    cfg = CollectConfig(mode="synthetic", synthetic=kind, clips=clips, workers=workers, seed=5)
    w = StoreWriter(root, 128, 128)
    t = time.perf_counter()
    res = generate_synthetic(w, cfg)
    return sum(r.frames for r in res) / (time.perf_counter() - t)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--video", type=Path, default=None)
    ap.add_argument("--clips", type=int, default=32, help="synthetic clips per measurement")
    ap.add_argument("--width", type=int, default=1280)
    ap.add_argument("--height", type=int, default=720)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory() as d:
        d = Path(d)
        video = args.video or make_video(d / "bench.mp4", width=args.width, height=args.height)
        import cv2

        cap = cv2.VideoCapture(str(video))
        width, height = int(cap.get(cv2.CAP_PROP_FRAME_WIDTH)), int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT))
        cap.release()
        dec1, n = decode_fps(video)
        ing, n_ing, n_clips = ingest_fps(video, d / "store")
        dec2, _ = decode_fps(video)
        dec = max(dec1, dec2)
        cpus = os.cpu_count() or 1
        out = {
            "video": str(args.video) if args.video else f"generated {args.width}x{args.height} H.264, 30 fps",
            "width": width,
            "height": height,
            "frames": n,
            "decode_fps": round(dec, 1),
            "ingest_fps": round(ing, 1),
            "ingest_over_decode": round(ing / dec, 3),
            "ingest_clips": n_clips,
            "synthetic_loco_fps": round(synthetic_fps("loco", args.clips, 0, d / "s1"), 1),
            "synthetic_loco_fps_1proc": round(synthetic_fps("loco", args.clips, 1, d / "s2"), 1),
            "synthetic_mani_fps": round(synthetic_fps("mani", args.clips, 0, d / "s3"), 1),
            "cpus": cpus,
        }
        assert n_ing == n, (n_ing, n)
    print(json.dumps(out) if args.json else json.dumps(out, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
