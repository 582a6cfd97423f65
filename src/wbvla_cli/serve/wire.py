"""The wire format: msgpack maps with an explicit array encoding, checked before anything reads them.

An array travels as ``{"__nd__": [dtype, shape, bytes]}`` with dtype one of :data:`DTYPES` (little-endian),
shape a list of non-negative ints and ``len(bytes) == prod(shape) * itemsize``. Nothing else is decoded into
objects (no pickle, no extension types). A message longer than its limit is refused before it is parsed.

With a shared secret every message is two frames, ``[mac, body]``, mac = HMAC-SHA256(secret, body); a message
whose mac does not match is dropped and counted, never parsed.
"""

from __future__ import annotations

import hashlib
import hmac
import math
from typing import Any

import msgpack
import numpy as np

VERSION = 1
DTYPES = {"|u1": np.uint8, "<f4": np.float32, "<f8": np.float64, "<i4": np.int32, "<i8": np.int64}
MAX_BYTES = 4 << 20  # a 224x224x3 frame is 150 KB; 4 MiB leaves room and bounds memory
MAX_DEPTH = 8


class WireError(ValueError):
    """A message that is not what the protocol allows; its text names the problem in one line."""


def _encode(o: Any) -> Any:
    if isinstance(o, np.ndarray):
        a = np.ascontiguousarray(o)
        if a.dtype.str not in DTYPES:
            a = a.astype(np.float32 if a.dtype.kind == "f" else np.int64)
        return {"__nd__": [a.dtype.str, list(a.shape), a.tobytes()]}
    if isinstance(o, np.generic):
        return o.item()
    raise TypeError(f"cannot send a {type(o).__name__}")


def pack(obj: Any) -> bytes:
    return msgpack.packb(obj, default=_encode, use_bin_type=True)


def _array(spec: Any) -> np.ndarray:
    if not (isinstance(spec, list) and len(spec) == 3):
        raise WireError("an array is [dtype, shape, bytes]")
    dtype, shape, data = spec
    if dtype not in DTYPES:
        raise WireError(f"array dtype {dtype!r} not allowed (one of {', '.join(DTYPES)})")
    if not (
        isinstance(shape, list) and len(shape) <= 4 and all(isinstance(s, int) and s >= 0 for s in shape)
    ):
        raise WireError(f"array shape {shape!r} is not a list of at most 4 non-negative ints")
    if not isinstance(data, bytes):
        raise WireError("array data is not bytes")
    want = math.prod(shape) * np.dtype(DTYPES[dtype]).itemsize
    if len(data) != want:
        raise WireError(f"array of shape {shape} and dtype {dtype} needs {want} bytes, got {len(data)}")
    return np.frombuffer(data, dtype=DTYPES[dtype]).reshape(shape)


def _decode(o: Any, depth: int = 0) -> Any:
    if depth > MAX_DEPTH:
        raise WireError("message nested too deeply")
    if isinstance(o, dict):
        if "__nd__" in o:
            if len(o) != 1:
                raise WireError("an array map has the single key __nd__")
            return _array(o["__nd__"])
        if not all(isinstance(k, str) for k in o):
            raise WireError("map keys must be strings")
        return {k: _decode(v, depth + 1) for k, v in o.items()}
    if isinstance(o, list):
        return [_decode(v, depth + 1) for v in o]
    return o


def unpack(data: bytes, max_bytes: int = MAX_BYTES) -> dict[str, Any]:
    """The message map; a WireError on anything malformed (never another exception type)."""
    if len(data) > max_bytes:
        raise WireError(f"message of {len(data)} bytes over the {max_bytes}-byte limit")
    try:
        obj = msgpack.unpackb(data, raw=False, strict_map_key=True, max_bin_len=max_bytes, max_str_len=1 << 16,
                              max_array_len=1 << 16, max_map_len=256, max_ext_len=0)  # fmt: skip
    except Exception as e:  # msgpack raises several types for bad bytes
        raise WireError(f"not a msgpack message ({type(e).__name__})") from None
    if not isinstance(obj, dict):
        raise WireError("a message is a map")
    return _decode(obj)


def mac(secret: bytes, body: bytes) -> bytes:
    return hmac.new(secret, body, hashlib.sha256).digest()


def frames(body: bytes, secret: bytes | None) -> list[bytes]:
    return [mac(secret, body), body] if secret else [body]


def open_frames(parts: list[bytes], secret: bytes | None) -> bytes:
    """The body of a received message, its mac checked when a secret is set."""
    if secret:
        if len(parts) != 2 or not hmac.compare_digest(parts[0], mac(secret, parts[1])):
            raise WireError("unauthenticated message (bad or missing mac)")
        return parts[1]
    if len(parts) != 1:
        raise WireError(f"a message is one frame, got {len(parts)}")
    return parts[0]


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
