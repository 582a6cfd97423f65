"""The wire format: a msgpack map with an explicit array encoding, in frames, checked before anything reads it.

A message is one ZeroMQ multipart message: a msgpack map (frame 0), then one frame per large array. An array
travels as ``{"__nd__": [dtype, shape, data]}`` with dtype one of :data:`DTYPES` (little-endian), shape a list
of at most 4 non-negative ints, and data either the bytes themselves (arrays up to :data:`INLINE_BYTES`) or the
index ``k >= 1`` of the frame that holds them (larger arrays: the head image goes from its own memory to the
socket and is read in place on the other side, never copied through msgpack). Each extra frame is referenced by
exactly one array and ``len(data) == prod(shape) * itemsize``. Nothing else is decoded into objects (no pickle,
no extension types). A message longer than its limit or of more than :data:`MAX_FRAMES` frames is refused
before it is parsed.

With a shared secret a message is ``[mac, *frames]``, mac = HMAC-SHA256 over every frame with its length; a
message whose mac does not match is dropped and counted, never parsed.
"""

from __future__ import annotations

import hashlib
import hmac
import math
from collections.abc import Sequence
from typing import Any

import msgpack
import numpy as np

VERSION = 2
DTYPES = {"|u1": np.uint8, "<f4": np.float32, "<f8": np.float64, "<i4": np.int32, "<i8": np.int64}
MAX_BYTES = 4 << 20  # a 224x224x3 frame is 150 KB; 4 MiB leaves room and bounds memory
MAX_FRAMES = 8
INLINE_BYTES = 4096  # arrays larger than this get their own frame

Frames = Sequence[Any]  # bytes or anything with a contiguous buffer: memoryviews, arrays, zmq Frames


class WireError(ValueError):
    """A message that is not what the protocol allows; its text names the problem in one line."""


class Encoder:
    """:func:`encode` with one msgpack packer kept between messages (a socket's owner keeps one: not for
    several threads at once). What it sends is byte for byte what :func:`encode` sends."""

    def __init__(self) -> None:
        self._extra: list[np.ndarray] = []
        self._packer = msgpack.Packer(default=self._default, use_bin_type=True, autoreset=True)

    def _default(self, o: Any) -> Any:
        if isinstance(o, np.ndarray):
            a = o if o.flags.c_contiguous else np.ascontiguousarray(o)
            ds = a.dtype.str
            if ds not in DTYPES:
                a = a.astype(np.float32 if a.dtype.kind == "f" else np.int64)
                ds = a.dtype.str
            extra = self._extra
            if a.nbytes > INLINE_BYTES and len(extra) < MAX_FRAMES - 1:
                extra.append(a)
                return {"__nd__": [ds, list(a.shape), len(extra)]}
            return {"__nd__": [ds, list(a.shape), a.tobytes()]}
        if isinstance(o, np.generic):
            return o.item()
        raise TypeError(f"cannot send a {type(o).__name__}")

    def __call__(self, obj: Any) -> list[Any]:
        extra: list[np.ndarray] = []
        self._extra = extra
        try:
            head = self._packer.pack(obj)
        except Exception:
            self._packer.reset()  # a failed pack leaves its partial bytes in the buffer
            raise
        return [head, *extra]


def encode(obj: Any) -> list[Any]:
    """The frames of a message: its msgpack map, then each large array's own memory (not copied)."""
    return Encoder()(obj)


_ITEMSIZE = {k: np.dtype(v).itemsize for k, v in DTYPES.items()}
_NP_DTYPE = {k: np.dtype(v) for k, v in DTYPES.items()}
# (dtype, shape) pairs already checked -> (numpy dtype, byte length): a robot sends the same few every tick,
# so the per-array checks run once per layout; bounded, so hostile layouts cannot grow it
_LAYOUTS: dict[tuple[Any, ...], tuple[np.dtype, int]] = {}
_MAX_LAYOUTS = 64


def _layout(dtype: Any, shape: Any) -> tuple[np.dtype, int]:
    if type(shape) is list and len(shape) <= 4 and all(type(s) is int for s in shape):  # hashable, small
        key = (dtype, *shape)
        hit = _LAYOUTS.get(key) if type(dtype) is str else None
        if hit is not None:
            return hit
    if type(dtype) is not str or dtype not in DTYPES:
        raise WireError(f"array dtype {str(dtype)[:40]!r} not allowed (one of {', '.join(DTYPES)})")
    if type(shape) is not list or len(shape) > 4 or not all(type(s) is int and s >= 0 for s in shape):
        raise WireError(f"array shape {str(shape)[:60]} is not a list of at most 4 non-negative ints")
    out = (_NP_DTYPE[dtype], math.prod(shape) * _ITEMSIZE[dtype])
    if len(_LAYOUTS) < _MAX_LAYOUTS:
        _LAYOUTS[(dtype, *shape)] = out
    return out


def _array(spec: Any, frames: Frames, used: set[int]) -> np.ndarray:
    if type(spec) is not list or len(spec) != 3:
        raise WireError("an array is [dtype, shape, data]")
    dtype, shape, data = spec
    np_dtype, want = _layout(dtype, shape)
    if type(data) is int:
        if not 1 <= data < len(frames) or data in used:
            raise WireError(f"array frame {data} is not an unused frame of this message")
        used.add(data)
        data = frames[data]
    elif type(data) is not bytes:
        raise WireError("array data is neither bytes nor a frame index")
    if len(data) != want:
        raise WireError(f"array of shape {shape} and dtype {dtype} needs {want} bytes, got {len(data)}")
    return np.ndarray(shape, np_dtype, data)  # a read-only view of the received bytes


def _unpack(head: Any, max_bytes: int, hook: Any = None) -> Any:
    """msgpack's unpacking with the protocol's limits (no extension types, bounded strings, lists and maps)."""
    return msgpack.unpackb(head, raw=False, strict_map_key=True, object_hook=hook, max_bin_len=max_bytes,
                           max_str_len=1 << 16, max_array_len=1 << 16, max_map_len=256, max_ext_len=0)  # fmt: skip


def decode(frames: Frames, max_bytes: int = MAX_BYTES) -> dict[str, Any]:
    """The message map of a message's frames; a WireError on anything malformed (never another exception)."""
    if not 1 <= len(frames) <= MAX_FRAMES:
        raise WireError(f"a message is 1 to {MAX_FRAMES} frames, got {len(frames)}")
    frames = [
        f if type(f) is bytes else memoryview(f).cast("B") for f in frames
    ]  # zmq Frames, arrays: in place
    size = sum(len(f) for f in frames)
    if size > max_bytes:
        raise WireError(f"message of {size} bytes over the {max_bytes}-byte limit")
    used: set[int] = set()

    def hook(m: dict[str, Any]) -> Any:  # each map as msgpack builds it: arrays become arrays, in one pass
        if "__nd__" in m:
            if len(m) != 1:
                raise WireError("an array map has the single key __nd__")
            return _array(m["__nd__"], frames, used)
        return m

    try:
        obj = _unpack(frames[0], max_bytes, hook)
    except WireError:
        raise
    except Exception as e:  # msgpack raises several types for bad bytes (and for keys that are not strings)
        raise WireError(f"not a msgpack message ({type(e).__name__})") from None
    if type(obj) is not dict:
        raise WireError("a message is a map")
    if len(used) != len(frames) - 1:
        raise WireError(f"{len(frames) - 1 - len(used)} frame(s) of this message belong to no array")
    return obj


def mac(secret: bytes, frames: Frames) -> bytes:
    h = hmac.new(secret, digestmod=hashlib.sha256)
    for f in frames:  # each frame's length first, so frames cannot be re-cut without breaking the mac
        h.update(memoryview(f).nbytes.to_bytes(8, "little"))
        h.update(f)
    return h.digest()


def sign(frames: list[Any], secret: bytes | None) -> list[Any]:
    """The frames as sent: a mac frame first when a secret is set."""
    return [mac(secret, frames), *frames] if secret else frames


def verify(parts: Sequence[Any], secret: bytes | None) -> Sequence[Any]:
    """The message frames of what was received, its mac checked when a secret is set."""
    if secret:
        if len(parts) < 2 or not hmac.compare_digest(bytes(parts[0]), mac(secret, parts[1:])):
            raise WireError("unauthenticated message (bad or missing mac)")
        return parts[1:]
    return parts


# ----------------------------------------------------------------------------- robot-side messages
def start_message(start) -> dict[str, Any]:
    """The ``reset`` request of an :class:`~wbvla_cli.contracts.EpisodeStart`."""
    return {"kind": "reset", "start": {
        "instruction": start.instruction, "robot": start.robot, "arm_default": np.asarray(start.arm_default, np.float64),
        "arm_lower": np.asarray(start.arm_lower, np.float64), "arm_upper": np.asarray(start.arm_upper, np.float64),
        "stance_height": float(start.stance_height)}}  # fmt: skip


def observation_message(obs) -> dict[str, Any]:
    """The ``act`` request of a :class:`~wbvla_cli.contracts.RobotObservation` (float64 on the wire: exact)."""
    p = obs.proprio
    return {"kind": "act", "obs": {
        "image": obs.head_rgb, "joint_pos": np.asarray(p.joint_pos, np.float64),
        "joint_vel": np.asarray(p.joint_vel, np.float64), "base_quat": np.asarray(p.base_quat, np.float64),
        "stance_height": float(p.stance_height), "time": float(obs.time), "instruction": obs.instruction}}  # fmt: skip


# ----------------------------------------------------------------------------- observations
def finite_array(
    obs: dict[str, Any], key: str, shape: tuple[int, ...], dtypes: tuple[type, ...]
) -> np.ndarray:
    if key not in obs:
        raise WireError(f"observation has no {key!r}")
    a = obs[key]
    if not isinstance(a, np.ndarray):
        raise WireError(f"observation {key!r} is a {type(a).__name__}, not an array")
    if a.shape != shape:
        raise WireError(f"observation {key!r} has shape {list(a.shape)}, expected {list(shape)}")
    if a.dtype.type not in dtypes:
        raise WireError(
            f"observation {key!r} has dtype {a.dtype}, expected {', '.join(d.__name__ for d in dtypes)}"
        )
    if a.dtype.kind == "f" and not np.isfinite(a).all():
        raise WireError(f"observation {key!r} holds NaN or inf")
    return a


def finite_float(obs: dict[str, Any], key: str) -> float:
    v = obs.get(key)
    if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
        raise WireError(f"observation {key!r} is not a finite number")
    return float(v)


def check_observation(obs: Any, image_size: int, joints: int) -> dict[str, Any]:
    """An observation map checked against the policy's metadata: head RGB (S, S, 3) uint8, joint positions
    and velocities (J,), base quaternion (4,), stance height, time, instruction."""
    if not isinstance(obs, dict):
        raise WireError("obs is not a map")
    floats = (np.float32, np.float64)
    out = {
        "image": finite_array(obs, "image", (image_size, image_size, 3), (np.uint8,)),
        "joint_pos": finite_array(obs, "joint_pos", (joints,), floats),
        "joint_vel": finite_array(obs, "joint_vel", (joints,), floats),
        "base_quat": finite_array(obs, "base_quat", (4,), floats),
        "stance_height": finite_float(obs, "stance_height"),
        "time": finite_float(obs, "time"),
    }
    instr = obs.get("instruction")
    if not isinstance(instr, str) or not 0 < len(instr) <= 512:
        raise WireError("observation 'instruction' is not a string of 1 to 512 characters")
    out["instruction"] = instr
    return out


_ACT_KEYS = frozenset({"kind", "id", "obs"})
_OBS_KEYS = frozenset(
    {"image", "joint_pos", "joint_vel", "base_quat", "stance_height", "time", "instruction"}
)


def fast_act(
    frames: Frames, image_size: int, joints: int, max_bytes: int = MAX_BYTES
) -> tuple[int, dict] | None:
    """``(id, observation)`` of an ``act`` request in the exact form :class:`~wbvla_cli.serve.client.PolicyClient`
    sends every tick (two frames, the image in the second, float64 proprioception), checked as
    :func:`decode` and :func:`check_observation` check it, in one pass with the three proprioception arrays as
    views of one buffer; ``None`` for any other message, which then takes the general path (and gets its
    one-line error there). Never raises."""
    try:
        if len(frames) != 2:
            return None
        head, img = memoryview(frames[0]), memoryview(frames[1])
        if head.nbytes + img.nbytes > max_bytes or img.nbytes != image_size * image_size * 3:
            return None
        m = _unpack(head, max_bytes)
        if type(m) is not dict or m.keys() != _ACT_KEYS or m["kind"] != "act" or type(m["id"]) is not int:
            return None
        o = m["obs"]
        if type(o) is not dict or o.keys() != _OBS_KEYS:
            return None
        spec = o["image"]
        if (
            type(spec) is not dict
            or len(spec) != 1
            or spec.get("__nd__") != ["|u1", [image_size, image_size, 3], 1]
        ):
            return None
        raw = []
        for key, n in (("joint_pos", joints), ("joint_vel", joints), ("base_quat", 4)):
            spec = o[key]
            if type(spec) is not dict or len(spec) != 1:
                return None
            a = spec.get("__nd__")
            if type(a) is not list or len(a) != 3 or a[0] != "<f8" or a[1] != [n]:
                return None
            if type(a[2]) is not bytes or len(a[2]) != 8 * n:
                return None
            raw.append(a[2])
        v = np.frombuffer(b"".join(raw), np.float64)
        if not np.isfinite(v).all():
            return None
        sh, t, instr = o["stance_height"], o["time"], o["instruction"]
        if type(sh) is not float or type(t) is not float or not math.isfinite(sh) or not math.isfinite(t):
            return None
        if type(instr) is not str or not 0 < len(instr) <= 512:
            return None
        j2 = 2 * joints
        return m["id"], {"image": np.ndarray((image_size, image_size, 3), np.uint8, img), "joint_pos": v[:joints],
                         "joint_vel": v[joints:j2], "base_quat": v[j2:], "stance_height": sh, "time": t,
                         "instruction": instr}  # fmt: skip
    except Exception:  # anything odd: the general path decides and names the problem
        return None


def decode_flat(frames: Frames, max_bytes: int = MAX_BYTES) -> dict[str, Any] | None:
    """:func:`decode` of a one-frame message whose values are scalars, strings, inline arrays or maps of
    scalars (a server's ``act`` reply), without a Python call per map; ``None`` for anything else (deeper
    nesting, lists, extra frames), which then takes :func:`decode`. Raises WireError as :func:`decode` does."""
    if len(frames) != 1:
        return None
    head = memoryview(frames[0])
    if head.nbytes > max_bytes:
        raise WireError(f"message of {head.nbytes} bytes over the {max_bytes}-byte limit")
    try:
        m = _unpack(head, max_bytes)
    except Exception as e:
        raise WireError(f"not a msgpack message ({type(e).__name__})") from None
    if type(m) is not dict:
        raise WireError("a message is a map")
    for k, v in m.items():
        tv = type(v)
        if tv is dict:
            if "__nd__" in v:
                if len(v) != 1:
                    raise WireError("an array map has the single key __nd__")
                m[k] = _array(v["__nd__"], (), set())
            elif any(type(x) in (dict, list) for x in v.values()):
                return None
        elif tv is list:
            return None
    return m
