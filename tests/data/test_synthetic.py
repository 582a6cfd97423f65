"""The synthetic generators and the ego-motion labeller measured on their ground truth."""

from __future__ import annotations

import math

import numpy as np
import pytest

from wbvla_cli.data import egomotion as E
from wbvla_cli.data import primitives as P
from wbvla_cli.data.synth_loco import LocoGenerator, LocoSynthConfig


@pytest.fixture(scope="module")
def loco_clips():
    g = LocoGenerator(LocoSynthConfig(), seed=21)
    clips = [g.clip(i) for i in range(16)]  # two of each primitive
    g.close()
    return clips


def _yaw(q: np.ndarray) -> float:
    w, x, y, z = q
    return math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))


def test_ground_truth_poses_follow_the_primitive(loco_clips):
    for c in loco_clips:
        prim = c.attrs["primitive"]
        pose = c.per_frame["camera_pose"]
        assert c.frames.shape == (45, 128, 128, 3) and pose.shape == (45, 7)
        assert (c.per_frame["primitive_gt"] == P.code(prim)).all()
        yaw0 = _yaw(pose[0, 3:])
        d = pose[-1, :3] - pose[0, :3]
        ahead = d[0] * math.cos(yaw0) + d[1] * math.sin(yaw0)
        left = -d[0] * math.sin(yaw0) + d[1] * math.cos(yaw0)
        dyaw = (_yaw(pose[-1, 3:]) - yaw0 + math.pi) % (2 * math.pi) - math.pi
        checks = {
            "advance": ahead > 0.8,
            "retreat": ahead < -0.5,
            "sidestep-left": left > 0.4,
            "sidestep-right": left < -0.4,
            "turn-left": dyaw > 0.8,
            "turn-right": dyaw < -0.8,
            "squat-down": d[2] < -0.2,
            "stand-up": d[2] > 0.2,
        }
        assert checks[prim], (prim, ahead, left, dyaw, d[2])


def test_generation_is_deterministic_by_seed():
    a = LocoGenerator(LocoSynthConfig(clip_seconds=1.0), seed=3).clip(5)
    b = LocoGenerator(LocoSynthConfig(clip_seconds=1.0), seed=3).clip(5)
    c = LocoGenerator(LocoSynthConfig(clip_seconds=1.0), seed=4).clip(5)
    np.testing.assert_array_equal(a.frames, b.frames)
    assert not np.array_equal(a.frames, c.frames)


def test_labeller_recovers_the_primitives(loco_clips):
    """Per-clip accuracy on clips it has not been tuned on (docs/data.md has the 400-clip figure)."""
    hits = [E.label_clip(c.frames, c.attrs["fps"])[0] == c.attrs["primitive"] for c in loco_clips]
    assert np.mean(hits) >= 0.8, hits


def test_still_footage_is_still_and_segmentation_covers_every_frame(loco_clips):
    still = np.repeat(loco_clips[0].frames[:1], 30, axis=0)
    assert E.label_clip(still, 15.0)[0] == P.STILL
    seq = np.concatenate([loco_clips[i].frames for i in (0, 4, 1)] + [still])
    starts, motions = E.analyse(seq, 15.0, None)
    segs = E.segment(len(seq), starts, motions, 15.0)
    assert segs[0].start == 0 and segs[-1].end == len(seq)
    assert all(a.end == b.start for a, b in zip(segs, segs[1:], strict=False))
    assert [s.primitive for s in segs] == ["advance", "turn-left", "retreat", "still"]
    for s, true_start in zip(segs, (0, 45, 90, 135), strict=True):
        assert abs(s.start - true_start) <= 6


def test_mani_generator_reaches_and_records_joints():
    from wbvla_cli.data.synth_mani import ManiGenerator, ManiSynthConfig

    g = ManiGenerator(ManiSynthConfig(clip_seconds=2.0), seed=1)
    for i in range(3):
        c = g.clip(i)
        arms = c.per_frame["arm_joints"]
        assert arms.shape == (30, 14) and np.isfinite(arms).all()
        moving = slice(0, 7) if c.attrs["arm"] == "left" else slice(7, 14)
        still = slice(7, 14) if c.attrs["arm"] == "left" else slice(0, 7)
        assert np.ptp(arms[:, moving], axis=0).max() > 0.2
        assert np.ptp(arms[:, still], axis=0).max() < 1e-6
        assert c.attrs["reach_error_m"] < 0.02
        assert c.attrs["instruction"].startswith("pick up the ")
        assert c.frames.std() > 5  # a scene, not a blank frame
    g.close()
