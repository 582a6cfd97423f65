"""Automatic primitive labels from camera ego-motion (sparse optical flow and the essential matrix).

For frame pairs about ``pair_seconds`` apart: Shi-Tomasi corners are tracked with pyramidal
Lucas-Kanade (forward-backward checked); the essential matrix (RANSAC) and ``recoverPose`` give the
camera rotation R and translation direction. The rotation's share of the flow decides between a turn
and a translation: the flow a pure rotation predicts (the homography K R K^-1) is compared with what is
left after removing it. A translation is classified by the camera's motion direction c = -R^T t:

* lateral (|c_x| dominant): sidestep-left or -right;
* in the camera's y-z plane, rotated by the assumed camera pitch: ahead is advance, behind is retreat,
  down is squat-down, up is stand-up (four 90-degree sectors, so the labels hold for pitches within
  about 40 degrees of the assumed one).

Pairs with a median flow under ``still_px`` (scaled to a 128-pixel frame) are ``still``. A clip's label
is the flow-weighted vote of its pairs; its confidence is the winning share of the vote times the
share of pairs that could be measured. :func:`segment` cuts a long video into clips of one label.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np

from wbvla_cli.data import primitives as P

LABELS = P.LOCOMOTION + (P.STILL,)


@dataclass(frozen=True)
class LabelConfig:
    pair_seconds: float = 0.3
    camera_pitch_deg: float = 20.0  # assumed downward pitch of the camera
    fovy_deg: float = 60.0  # assumed vertical field of view when the intrinsics are unknown
    still_px: float = 0.35  # median flow per pair (pixels of a 128-pixel frame) below which nothing moves
    rotation_ratio: float = 1.2  # rotation flow / translation flow above which a pair is a turn
    max_corners: int = 200
    min_tracks: int = 12
    smooth_seconds: float = 0.6  # majority filter over per-pair labels (segmentation)
    min_clip_seconds: float = 0.6  # shorter runs merge into a neighbour (segmentation)


@dataclass
class PairMotion:
    label: str
    flow_px: float  # median flow magnitude (pixels of the analysed frame)
    rot_px: float
    trans_px: float
    direction: tuple[
        float, float, float
    ]  # camera motion direction in camera-1 coordinates (x right, y down, z ahead)
    yaw: float  # rad, positive = turning left
    tracks: int


def default_K(width: int, height: int, fovy_deg: float) -> np.ndarray:
    f = (height / 2.0) / math.tan(math.radians(fovy_deg) / 2.0)
    return np.array([[f, 0, width / 2.0], [0, f, height / 2.0], [0, 0, 1.0]])


_CLAHE = cv2.createCLAHE(clipLimit=3.0, tileGridSize=(4, 4))


def to_gray(frame: np.ndarray) -> np.ndarray:
    """Grayscale with local contrast equalisation (dim rooms and low-contrast walls still give corners)."""
    g = cv2.cvtColor(frame, cv2.COLOR_RGB2GRAY) if frame.ndim == 3 else frame
    return _CLAHE.apply(np.ascontiguousarray(g))


def pair_motion(g0: np.ndarray, g1: np.ndarray, K: np.ndarray, cfg: LabelConfig) -> PairMotion | None:
    """The ego-motion between two grayscale frames, or None when too little can be tracked."""
    h, w = g0.shape[:2]
    scale = 128.0 / min(h, w)
    p0 = cv2.goodFeaturesToTrack(
        g0,
        maxCorners=cfg.max_corners,
        qualityLevel=0.005,
        minDistance=max(3, int(min(h, w) / 40)),
        blockSize=5,
    )
    if p0 is None or len(p0) < cfg.min_tracks:
        return None
    criteria = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 20, 0.03)
    p1, st, _ = cv2.calcOpticalFlowPyrLK(g0, g1, p0, None, winSize=(11, 11), maxLevel=2, criteria=criteria)  # type: ignore[call-overload]
    if p1 is None:
        return None
    p0b, st2, _ = cv2.calcOpticalFlowPyrLK(g1, g0, p1, None, winSize=(11, 11), maxLevel=2, criteria=criteria)  # type: ignore[call-overload]
    ok = (st.ravel() == 1) & (st2.ravel() == 1) & (np.linalg.norm((p0b - p0).reshape(-1, 2), axis=1) < 0.7)
    a = p0.reshape(-1, 2)[ok].astype(np.float64)
    b = p1.reshape(-1, 2)[ok].astype(np.float64)
    if len(a) < cfg.min_tracks:
        return None
    flow = np.linalg.norm(b - a, axis=1)
    med = float(np.median(flow))
    if med * scale < cfg.still_px:
        return PairMotion(P.STILL, med, 0.0, med, (0.0, 0.0, 0.0), 0.0, len(a))
    E, mask = cv2.findEssentialMat(a, b, K, method=cv2.RANSAC, prob=0.999, threshold=0.5 / scale)
    if E is None:
        return None
    if E.shape != (3, 3):
        E = E[:3]
    n_in, R, t, mask = cv2.recoverPose(E, a, b, K, mask=mask)
    if n_in < cfg.min_tracks // 2:
        return None
    inl = mask.ravel() > 0
    a_in, b_in = a[inl], b[inl]
    # flow of a pure rotation: x_b ~ K R K^-1 x_a
    H = K @ R @ np.linalg.inv(K)
    ah = np.concatenate([a_in, np.ones((len(a_in), 1))], axis=1) @ H.T
    a_rot = ah[:, :2] / ah[:, 2:3]
    rot_px = float(np.median(np.linalg.norm(a_rot - a_in, axis=1)))
    trans_px = float(np.median(np.linalg.norm(b_in - a_rot, axis=1)))
    c = (-R.T @ t).ravel()
    c = c / (np.linalg.norm(c) + 1e-12)
    rvec = cv2.Rodrigues(R)[0].ravel()
    p = math.radians(cfg.camera_pitch_deg)
    up = np.array([0.0, -math.cos(p), -math.sin(p)])  # world up in camera coordinates (y down, pitched)
    # R maps camera-1 to camera-2 coordinates: the camera itself turns by R^T, i.e. by -rvec
    yaw = float(-rvec @ up)
    if rot_px > cfg.rotation_ratio * trans_px and abs(yaw) > 0.5 * np.linalg.norm(rvec):
        label = "turn-left" if yaw > 0 else "turn-right"
    elif abs(c[0]) > math.hypot(c[1], c[2]):
        label = "sidestep-right" if c[0] > 0 else "sidestep-left"
    else:
        # rotate (z, y) by the pitch: ahead -> angle 0, down -> +90 degrees
        ang = math.degrees(math.atan2(c[1], c[2])) + cfg.camera_pitch_deg
        ang = (ang + 180.0) % 360.0 - 180.0
        if -45.0 <= ang < 45.0:
            label = "advance"
        elif 45.0 <= ang < 135.0:
            label = "squat-down"
        elif -135.0 <= ang < -45.0:
            label = "stand-up"
        else:
            label = "retreat"
    return PairMotion(label, med, rot_px, trans_px, (float(c[0]), float(c[1]), float(c[2])), yaw, len(a))


class PairStream:
    """Pair motions computed as frames arrive: frame i pairs with frame i + step for i a multiple of step.

    Only one grayscale frame is kept, so an hour of video labels in constant memory (ingestion uses it
    online; :func:`analyse` feeds it a clip).
    """

    def __init__(self, fps: float, K: np.ndarray | None, cfg: LabelConfig, step: int | None = None):
        self.cfg = cfg
        self.step = step if step is not None else max(1, int(round(cfg.pair_seconds * fps)))
        self.K = K
        self._prev: tuple[int, np.ndarray] | None = None
        self.starts: list[int] = []
        self.motions: list[PairMotion | None] = []

    def push(self, index: int, frame: np.ndarray) -> None:
        if index % self.step:
            return
        g = to_gray(np.asarray(frame))
        if self.K is None:
            h, w = g.shape[:2]
            self.K = default_K(w, h, self.cfg.fovy_deg)
        if self._prev is not None and self._prev[0] == index - self.step:
            self.starts.append(index - self.step)
            self.motions.append(pair_motion(self._prev[1], g, self.K, self.cfg))
        self._prev = (index, g)


def analyse(
    frames: Sequence[np.ndarray], fps: float, K: np.ndarray | None, cfg: LabelConfig = LabelConfig()
) -> tuple[list[int], list[PairMotion | None]]:
    """Pair motions at a stride of ``pair_seconds``: (first frame of each pair, motion or None).

    A clip shorter than the stride gives one pair, its first and last frames.
    """
    if len(frames) < 2:
        return [], []
    step = min(max(1, int(round(cfg.pair_seconds * fps))), len(frames) - 1)
    stream = PairStream(fps, K, cfg, step=step)
    for i in range(0, len(frames), step):
        stream.push(i, frames[i])
    return stream.starts, stream.motions


def vote(motions: Sequence[PairMotion | None]) -> tuple[str, float]:
    """A clip's label and confidence from its pair motions."""
    measured = [m for m in motions if m is not None]
    if not measured:
        return P.STILL, 0.0
    weights: dict[str, float] = {}
    for m in measured:
        w = 1.0 if m.label == P.STILL else max(m.flow_px, 1e-3)
        weights[m.label] = weights.get(m.label, 0.0) + w
    n_still = sum(1 for m in measured if m.label == P.STILL)
    if n_still > 0.6 * len(measured):
        label = P.STILL
        share = n_still / len(measured)
    else:
        moving = {k: v for k, v in weights.items() if k != P.STILL}
        label = max(moving, key=lambda k: moving[k])
        share = moving[label] / sum(moving.values())
    return label, float(share * len(measured) / len(motions))


def label_clip(
    frames: Sequence[np.ndarray], fps: float, K: np.ndarray | None = None, cfg: LabelConfig = LabelConfig()
) -> tuple[str, float]:
    """The primitive one clip performs, and a confidence in [0, 1]."""
    _, motions = analyse(frames, fps, K, cfg)
    return vote(motions)


@dataclass
class Segment:
    start: int  # first frame
    end: int  # one past the last frame
    primitive: str
    confidence: float


def segment(
    n_frames: int,
    starts: Sequence[int],
    motions: Sequence[PairMotion | None],
    fps: float,
    cfg: LabelConfig = LabelConfig(),
) -> list[Segment]:
    """Cut ``n_frames`` frames into contiguous clips of one label; every frame lands in exactly one clip."""
    if n_frames == 0:
        return []
    if not starts:
        return [Segment(0, n_frames, P.STILL, 0.0)]
    raw = [m.label if m is not None else None for m in motions]
    # fill unmeasured pairs from their neighbours, then a majority filter
    filled = list(raw)
    last = next((x for x in raw if x is not None), P.STILL)
    for i, x in enumerate(filled):
        filled[i] = last = x if x is not None else last
    step = starts[1] - starts[0] if len(starts) > 1 else max(1, n_frames)
    half = max(0, int(round(cfg.smooth_seconds * fps / step / 2)))
    smooth = []
    for i in range(len(filled)):
        window = filled[max(0, i - half) : i + half + 1]
        counts: dict[str, int] = {}
        for x in window:
            counts[str(x)] = counts.get(str(x), 0) + 1
        best = max(counts.values())
        smooth.append(filled[i] if counts[str(filled[i])] == best else max(counts, key=lambda k: counts[k]))
    # runs of pairs
    runs: list[list[int]] = []  # [label index, first pair, last pair]
    labels_idx = {lab: i for i, lab in enumerate(LABELS)}
    for i, lab in enumerate(smooth):
        li = labels_idx[str(lab)]
        if runs and runs[-1][0] == li:
            runs[-1][2] = i
        else:
            runs.append([li, i, i])
    min_pairs = max(1, int(math.ceil(cfg.min_clip_seconds * fps / step)))
    changed = True
    while changed and len(runs) > 1:
        changed = False
        lengths = [r[2] - r[1] + 1 for r in runs]
        j = int(np.argmin(lengths))
        if lengths[j] < min_pairs:
            if j == 0:
                k = 1
            elif j == len(runs) - 1:
                k = j - 1
            else:
                k = j - 1 if lengths[j - 1] >= lengths[j + 1] else j + 1
            lo, hi = min(runs[j][1], runs[k][1]), max(runs[j][2], runs[k][2])
            runs[k] = [runs[k][0], lo, hi]
            del runs[j]
            changed = True
            # merge equal neighbours
            merged: list[list[int]] = []
            for r in runs:
                if merged and merged[-1][0] == r[0]:
                    merged[-1][2] = r[2]
                else:
                    merged.append(r)
            runs = merged
    out = []
    for idx, (li, a, b) in enumerate(runs):
        f0 = 0 if idx == 0 else starts[a]
        f1 = n_frames if idx == len(runs) - 1 else starts[runs[idx + 1][1]]
        label = LABELS[li]
        _, conf = vote([m for m in motions[a : b + 1]])
        agree = np.mean([raw[i] == label for i in range(a, b + 1)])
        out.append(
            Segment(
                int(f0), int(f1), label, min(float(conf), float(agree)) if label != P.STILL else float(agree)
            )
        )
    return out
