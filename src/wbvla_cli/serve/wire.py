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

from wbvla_cli.serve.layout import Layout

VERSION = 2
DTYPES = {"|u1": np.uint8, "<f4": np.float32, "<f8": np.float64, "<i4": np.int32, "<i8": np.int64}
MAX_BYTES = 4 << 20  # a 224x224x3 frame is 150 KB; 4 MiB leaves room and bounds memory
MAX_FRAMES = 8
INLINE_BYTES = 4096  # arrays larger than this get their own frame
# numpy dtype -> its wire name (a dtype's .str is built anew on every call)
_DTYPE_NAMES = {np.dtype(k): k for k in DTYPES}

Frames = Sequence[Any]  # bytes or anything with a contiguous buffer: memoryviews, arrays, zmq Frames


class WireError(ValueError):
    """A message that is not what the protocol allows; its text names the problem in one line."""


class _Frames:
    """The packer's callback: an array as its ``__nd__`` map, the large ones kept in ``extra`` to travel as
    frames of their own. Held by the packer and by the :class:`Encoder`, it holds neither, so an encoder
    is freed as soon as it is dropped (a callback bound to the encoder would make a cycle, and every
    :func:`encode` would leave its packer's buffer to the cyclic collector)."""

    __slots__ = ("extra",)

    def __init__(self) -> None:
        self.extra: list[np.ndarray] = []

    def __call__(self, o: Any) -> Any:
        if isinstance(o, np.ndarray):
            a, ds = o, _DTYPE_NAMES.get(o.dtype)
            if ds is None:
                a = a.astype(np.float32 if a.dtype.kind == "f" else np.int64)
                ds = a.dtype.str
            extra = self.extra
            if a.nbytes > INLINE_BYTES and len(extra) < MAX_FRAMES - 1:
                # its own frame: its own memory, in C order
                extra.append(a if a.flags.c_contiguous else np.ascontiguousarray(a))
                return {"__nd__": [ds, list(a.shape), len(extra)]}
            return {"__nd__": [ds, list(a.shape), a.tobytes()]}  # tobytes copies in C order
        if isinstance(o, np.generic):
            return o.item()
        raise TypeError(f"cannot send a {type(o).__name__}")


class Encoder:
    """:func:`encode` with one msgpack packer kept between messages (a socket's owner keeps one: not for
    several threads at once). What it sends is byte for byte what :func:`encode` sends."""

    def __init__(self) -> None:
        self._frames = _Frames()
        self._packer = msgpack.Packer(default=self._frames, use_bin_type=True, autoreset=True)

    def __call__(self, obj: Any) -> list[Any]:
        extra: list[np.ndarray] = []
        self._frames.extra = extra
        try:
            head = self._packer.pack(obj)
        except Exception:
            self._packer.reset()  # a failed pack leaves its partial bytes in the buffer
            raise
        return [head, *extra]


def inline(a: np.ndarray) -> Any:
    """The map :class:`Encoder` writes for a small array, built here so that packing it needs no callback
    (the server's every reply saves one per array); an array the encoder would send otherwise (its own
    frame, a cast) is returned as it is, for the encoder."""
    ds = _DTYPE_NAMES.get(a.dtype)
    if ds is None or a.nbytes > INLINE_BYTES:
        return a
    return {"__nd__": [ds, list(a.shape), a.tobytes()]}  # tobytes: C order, as the encoder's contiguous copy


def encode(obj: Any) -> list[Any]:
    """The frames of a message: its msgpack map, then each large array's own memory (not copied)."""
    return Encoder()(obj)


_ITEMSIZE = {k: np.dtype(v).itemsize for k, v in DTYPES.items()}
_NP_DTYPE = {k: np.dtype(v) for k, v in DTYPES.items()}
_F8 = _NP_DTYPE["<f8"]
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


def _head(f: Any) -> bytes:
    return f if type(f) is bytes else bytes(memoryview(f))


_TICK_PATHS = tuple(("obs", k) for k in ("joint_pos", "joint_vel", "base_quat", "stance_height", "time"))


class TickReader:
    """The server's reading of the every-tick ``act`` request: a :class:`~wbvla_cli.serve.layout.Layout`
    learnt from the client's last request that the general path (:func:`decode`, :func:`check_observation`)
    accepted, so that the same keys, dtypes, shapes and instruction need no checking again. Per request:
    the layout's bytes compared, the image frame's length, the numbers finite, and the three
    proprioception arrays as views of one buffer. Every call here shows on the round trip."""

    def __init__(self, layout: Layout, image_size: int, joints: int, instruction: str):
        self.layout, self.image_size, self.joints, self.instruction = layout, image_size, joints, instruction
        self.image_bytes = image_size * image_size * 3

    @classmethod
    def learn(
        cls, frames: Frames, image_size: int | None = None, joints: int | None = None
    ) -> TickReader | None:
        """The reader of requests laid out as ``frames`` (an act request the general path accepted), when
        its image travels in frame 1 and its proprioception as inline float64 (else None: no fast path).
        ``image_size``, ``joints``: what the policy expects (the server's); None: the request's own."""
        if len(frames) != 2:
            return None
        head = _head(frames[0])
        try:
            raw = msgpack.unpackb(head, raw=False)
            o = raw["obs"]
            if image_size is None or joints is None:  # the client's own request: its sizes
                image_size, joints = int(o["image"]["__nd__"][1][0]), int(o["joint_pos"]["__nd__"][1][0])
            specs = [o[k]["__nd__"][:2] for k in ("image", "joint_pos", "joint_vel", "base_quat")]
            want = [["|u1", [image_size, image_size, 3]], ["<f8", [joints]], ["<f8", [joints]], ["<f8", [4]]]
            if specs != want or o["image"]["__nd__"][2] != 1 or type(o["instruction"]) is not str:
                return None
        except Exception:
            return None
        layout = Layout.learn(head, _TICK_PATHS, raw)
        return None if layout is None else cls(layout, image_size, joints, o["instruction"])

    def read(self, frames: Frames) -> tuple[int, dict[str, Any]] | None:
        """``(id, observation)`` of a request of this layout, checked; None for any other (the general path
        then decides, and names the problem). Never raises."""
        try:
            if len(frames) != 2:
                return None
            img = memoryview(frames[1])
            if img.nbytes != self.image_bytes:
                return None
            r = self.layout.read(_head(frames[0]))
            if r is None:
                return None
            rid, (jp, jv, bq, sh, t) = r
            if not (math.isfinite(sh) and math.isfinite(t)):
                return None
            v = np.frombuffer(jp + jv + bq, _F8)
            if not np.isfinite(v).all():
                return None
            j, s = self.joints, self.image_size
            return rid, {"image": np.ndarray((s, s, 3), np.uint8, img), "joint_pos": v[:j], "joint_vel": v[j : 2 * j],
                         "base_quat": v[2 * j :], "stance_height": sh, "time": t, "instruction": self.instruction}  # fmt: skip
        except Exception:
            return None


class TickWriter:
    """The client's writing of its every-tick ``act`` request: the :class:`~wbvla_cli.serve.layout.Layout`
    of the last one the general :class:`Encoder` wrote, filled with the new numbers (byte for byte what the
    encoder writes for them), while the instruction, the image size and the joint count stay the same."""

    def __init__(self, layout: Layout, image_size: int, joints: int, instruction: str):
        self.layout, self.joints, self.instruction = layout, joints, instruction
        self.image_shape = (image_size, image_size, 3)

    @classmethod
    def learn(cls, frames: Frames) -> TickWriter | None:
        """The writer of requests laid out as ``frames`` (an act request's frames, its id last), or None."""
        r = TickReader.learn(frames)
        return None if r is None else cls(r.layout, r.image_size, r.joints, r.instruction)

    def write(self, obs: Any, rid: int) -> list[Any] | None:
        """The frames of the request of the :class:`~wbvla_cli.contracts.RobotObservation` ``obs``; None
        when it does not fit this layout (the encoder then writes it, and a new layout is learnt)."""
        image, p = obs.head_rgb, obs.proprio
        if obs.instruction != self.instruction or type(image) is not np.ndarray or image.dtype != np.uint8:
            return None
        if image.shape != self.image_shape:
            return None
        values = [np.asarray(p.joint_pos, _F8).tobytes(), np.asarray(p.joint_vel, _F8).tobytes(),
                  np.asarray(p.base_quat, _F8).tobytes(), float(p.stance_height), float(obs.time)]  # fmt: skip
        head = self.layout.write(values, rid)  # None where an array's length differs
        if head is None:
            return None
        return [head, image if image.flags.c_contiguous else np.ascontiguousarray(image)]


_REPLY_PATHS = (("t_obs",), ("action",), ("chunk",), ("timing", "queue_ms"), ("timing", "infer_ms"))
_REPLY_KEYS = {"ok", "t_obs", "action", "chunk", "timing", "id"}
_TIMING_KEYS = {"queue_ms", "infer_ms"}


class ReplyReader:
    """The client's reading of the server's ``act`` replies: a :class:`~wbvla_cli.serve.layout.Layout` learnt
    from a reply the general decoder read, so that the next ones of the same layout are cut, not parsed."""

    def __init__(self, layout: Layout, arrays: list[tuple[np.dtype, tuple[int, ...]]]):
        self.layout, self.arrays = layout, arrays

    @classmethod
    def learn(cls, frames: Frames) -> ReplyReader | None:
        """The reader of replies laid out as ``frames`` (an ok act reply :func:`decode` accepted), or None."""
        if len(frames) != 1:
            return None
        head = _head(frames[0])
        try:
            raw = msgpack.unpackb(head, raw=False)
            if raw.keys() != _REPLY_KEYS or raw["ok"] is not True or raw["timing"].keys() != _TIMING_KEYS:
                return None
            arrays = []
            for k in ("action", "chunk"):
                dtype, shape, data = raw[k]["__nd__"]
                np_dtype, n = _layout(dtype, shape)
                if type(data) is not bytes or len(data) != n:
                    return None
                arrays.append((np_dtype, tuple(shape)))
        except Exception:
            return None
        layout = Layout.learn(head, _REPLY_PATHS, raw)
        return None if layout is None else cls(layout, arrays)

    def read(self, frames: Frames) -> dict[str, Any] | None:
        """The reply map (as :func:`decode` gives it) of a reply of this layout; None for any other."""
        if len(frames) != 1:
            return None
        r = self.layout.read(_head(frames[0]))
        if r is None:
            return None
        rid, (t, a, c, q, i) = r
        (da, sa), (dc, sc) = self.arrays
        return {"ok": True, "t_obs": t, "action": np.ndarray(sa, da, a), "chunk": np.ndarray(sc, dc, c),
                "timing": {"queue_ms": q, "infer_ms": i}, "id": rid}  # fmt: skip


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
