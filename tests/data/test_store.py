from __future__ import annotations

import numpy as np
import pytest

from wbvla_cli.data.store import (
    ClipInfo,
    ClipStore,
    SegmentData,
    SourceRecord,
    StoreError,
    StoreWriter,
    split_for,
)


def _seg(n: int, h: int = 16, w: int = 16, value: int | None = None) -> SegmentData:
    frames = np.zeros((n, h, w, 3), dtype=np.uint8)
    frames[:] = (np.arange(n) % 256)[:, None, None, None] if value is None else value
    return SegmentData(frames=frames, timestamps=np.arange(n) / 10.0, attrs={"source_kind": "synthetic"})


def _add(w: StoreWriter, name: str, n: int, prim: str = "advance", fps: float = 10.0) -> None:
    w.add_segment(name, _seg(n))
    w.commit(SourceRecord(f"k:{name}", name, name, n), [ClipInfo(name, name, 0, n, fps, prim)])


def test_roundtrip_metadata_and_frames(tmp_path):
    w = StoreWriter(tmp_path / "s", 16, 16, val_fraction=0.3)
    _add(w, "a", 20, "advance")
    _add(w, "b", 30, "turn-left")
    w.ensure_val()
    s = ClipStore(tmp_path / "s")
    assert len(s) == 2 and s.frames_total == 50
    assert {c.primitive for c in s.clips} == {"advance", "turn-left"}
    assert {c.split for c in s.clips} == {"train", "val"}  # ensure_val gives both splits
    np.testing.assert_array_equal(s.frame(1, 7)[0, 0], [7, 7, 7])
    assert s.frames(0, 2, 5).shape == (3, 16, 16, 3)
    summ = s.summary()
    assert (
        summ["clips"] == 2 and summ["frames"] == 50 and summ["primitives"] == {"advance": 1, "turn-left": 1}
    )
    assert summ["hours"] == pytest.approx(5.0 / 3600)
    with pytest.raises(IndexError):
        s.frame(0, 20)


def test_split_is_deterministic_and_near_the_fraction():
    ids = [f"clip-{i}" for i in range(2000)]
    a = [split_for(i, 0.1) for i in ids]
    assert a == [split_for(i, 0.1) for i in ids]
    assert 0.07 < a.count("val") / len(a) < 0.13


def test_pair_sampler_stays_inside_clips_and_honours_the_gap(tmp_path):
    w = StoreWriter(tmp_path / "s", 16, 16, val_fraction=0.0)
    _add(w, "short", 5)  # shorter than the gap: contributes nothing
    _add(w, "long", 40)
    _add(w, "fast", 60, fps=20.0)
    s = ClipStore(tmp_path / "s")
    ps = s.pair_sampler((0.5, 1.0), split="train")
    assert len(ps) == (40 - 5) + (60 - 10)
    rng = np.random.default_rng(0)
    seen = set()
    for _ in range(3000):
        clip, t, k = ps.sample(rng)
        c = s.clips[clip]
        assert c.clip_id != "short"
        kmin, kmax = round(0.5 * c.fps), round(1.0 * c.fps)
        assert 0 <= t and t + k < c.length and min(kmin, c.length - 1 - t) <= k <= kmax
        a, b = ps.read(clip, t, k)
        assert int(a[0, 0, 0]) == t and int(b[0, 0, 0]) == t + k  # frames encode their index
        seen.add((clip, t))
    assert len(seen) > 0.8 * len(ps)  # uniform over start frames


def test_no_pairs_is_one_clear_error(tmp_path):
    w = StoreWriter(tmp_path / "s", 16, 16, val_fraction=0.0)
    _add(w, "a", 5)
    with pytest.raises(StoreError, match="longer than the frame gap"):
        ClipStore(tmp_path / "s").pair_sampler((1.0, 2.0), split="train")
    with pytest.raises(StoreError, match="split 'val'"):
        ClipStore(tmp_path / "s").pair_sampler((0.1, 0.2), split="val")


def test_resolution_mismatch_and_missing_store(tmp_path):
    StoreWriter(tmp_path / "s", 16, 16)
    with pytest.raises(StoreError, match="16x16"):
        StoreWriter(tmp_path / "s", 32, 32)
    with pytest.raises(StoreError, match="not found"):
        ClipStore(tmp_path / "nope")


def test_failed_segment_leaves_nothing_and_store_stays_readable(tmp_path):
    w = StoreWriter(tmp_path / "s", 16, 16)
    _add(w, "good", 10)
    with pytest.raises(RuntimeError), w.segment("bad", {}) as seg:
        seg.append(_seg(4).frames, np.arange(4))
        raise RuntimeError("killed")
    with w.segment("aborted", {}) as seg:
        seg.append(_seg(4).frames, np.arange(4))
        seg.abort()
    names = sorted(p.name for p in (tmp_path / "s" / "segments").iterdir())
    assert names == ["good.h5"]
    # a segment written but never committed (a kill between the two) is removed on the next open
    w.add_segment("orphan", _seg(3))
    StoreWriter(tmp_path / "s", 16, 16)
    assert sorted(p.name for p in (tmp_path / "s" / "segments").iterdir()) == ["good.h5"]
    assert [c.clip_id for c in ClipStore(tmp_path / "s").clips] == ["good"]


def test_wrong_frame_shape_is_refused(tmp_path):
    w = StoreWriter(tmp_path / "s", 16, 16)
    with pytest.raises(StoreError, match="do not match"), w.segment("x", {}) as seg:
        seg.append(np.zeros((2, 8, 8, 3), np.uint8), np.arange(2))
