"""Fixed message layouts: the every-tick messages read and written without a msgpack pass each.

A robot sends the same ``act`` request ten times a second with new numbers in it: the same keys in the same
order, arrays of the same dtype and shape, the same instruction; the server answers with replies of one layout
too. msgpack is a prefix code: every value starts with a type byte, and a string's or a binary's length is
written before its bytes. Two messages of the same length whose bytes agree everywhere except inside the
payloads of some fixed-width values (a float64's 8 bytes, a binary's bytes) therefore decode to the same
structure, with only those values different. A :class:`Layout` holds one message that the general decoder
accepted, with those payloads marked: a message is read by comparing the bytes between them (a few slices,
compared in C) and cutting the payloads out, instead of building every map, list and string again and
checking them in Python; a message is written by joining the same bytes around new payloads.

The request id varies in width (msgpack writes small ints shorter), so it must be the last value of the
top-level map: everything before it keeps its offsets, and the id is the one msgpack value after them.

A layout is only learnt from a message whose bytes msgpack reproduces exactly from its decoded form (the
sender packs as we do) and whose marked payloads each occur exactly once in it. A message that differs
anywhere else is not read here: it takes the general path, which checks it and names its problem.
"""

from __future__ import annotations

import os
import struct
from collections.abc import Sequence
from typing import Any

import msgpack

_F64 = struct.Struct(">d")  # a msgpack float64's payload: big-endian, after its type byte 0xcb
Path = tuple[str, ...]  # keys from the top-level map down to a float, or to an array's map ({"__nd__": ...})


def _walk(obj: Any, path: Path) -> Any:
    for k in path:
        obj = obj[k]
    return obj


def _copy(obj: Any) -> Any:
    """A copy of a decoded msgpack structure's maps and lists (its strings and bytes are immutable)."""
    if type(obj) is dict:
        return {k: _copy(v) for k, v in obj.items()}
    if type(obj) is list:
        return [_copy(v) for v in obj]
    return obj


class Layout:
    """The bytes of one message with its variable payloads (slots) cut out, and the offset of its id."""

    def __init__(self, head: bytes, slots: Sequence[tuple[int, int, bool]], prefix: int,
                 perm: Sequence[int] | None = None):  # fmt: skip
        self.slots = list(slots)  # (start, end, is_float), in message order
        self.perm = None if perm is None else list(perm)  # perm[i]: the slot of the i-th path given
        self.prefix = prefix  # where the id starts
        self.segments: list[tuple[int, int, bytes]] = []  # the constant runs between the slots
        at = 0
        for a, b, _ in self.slots:
            self.segments.append((at, a, head[at:a]))
            at = b
        self.segments.append((at, prefix, head[at:prefix]))
        self.pieces = [s for _, _, s in self.segments]

    @classmethod
    def learn(cls, head: bytes, paths: Sequence[Path], decoded: Any = None) -> Layout | None:
        """The layout of the message ``head`` (the bytes of a msgpack map whose last key is ``"id"``, an int)
        whose slots are the values at ``paths``: floats, and inline arrays (their data). :meth:`read` and
        :meth:`write` give and take the values in the order of ``paths``. None where such a layout cannot be
        told apart safely (see the module's text). ``decoded``: ``head`` unpacked, where the caller has it."""
        try:
            raw = msgpack.unpackb(head, raw=False) if decoded is None else decoded
            if type(raw) is not dict or not raw or next(reversed(raw)) != "id" or type(raw["id"]) is not int:
                return None
            if msgpack.packb(raw, use_bin_type=True) != head:
                return None  # not packed as we pack: offsets would not carry over
            probe, marks = _copy(raw), []
            for path in paths:
                parent = _walk(probe, path[:-1])
                v = parent[path[-1]]
                if type(v) is float:
                    x = 1.0 + int.from_bytes(os.urandom(6), "little") / 2.0**48  # finite, of random bits
                    parent[path[-1]] = x
                    marks.append((_F64.pack(x), True))
                elif type(v) is dict and type(v.get("__nd__")) is list and type(v["__nd__"][2]) is bytes:
                    n = len(v["__nd__"][2])
                    if n < 8:
                        return None  # too short to find again for sure
                    data = os.urandom(n)
                    v["__nd__"][2] = data
                    marks.append((data, False))
                else:
                    return None
            packed = msgpack.packb(probe, use_bin_type=True)
        except Exception:  # a path that is not there, a value of another type: no layout
            return None
        prefix = len(head) - len(msgpack.packb(raw["id"]))
        if len(packed) != len(head):
            return None
        found = []
        for i, (mark, is_float) in enumerate(marks):  # each found exactly once, before the id
            a = packed.find(mark)
            if a < 0 or packed.find(mark, a + 1) >= 0 or a + len(mark) > prefix:
                return None
            found.append((a, a + len(mark), is_float, i))
        found.sort()
        if any(b > a2 for (_, b, _, _), (a2, _, _, _) in zip(found, found[1:], strict=False)):
            return None
        slots = [(a, b, f) for a, b, f, _ in found]
        order = [i for _, _, _, i in found]  # order[k]: the path of the k-th slot in the message
        perm = None if order == sorted(order) else [order.index(i) for i in range(len(order))]
        return cls(head, slots, prefix, perm)

    def read(self, head: bytes) -> tuple[int, list[Any]] | None:
        """``(id, values)`` of a message of this layout (floats as floats, array data as bytes, in the order
        of the paths it was learnt with); None for any other message."""
        if not self.prefix < len(head) <= self.prefix + 9:  # an int is 1 to 9 bytes
            return None
        for a, b, seg in self.segments:
            if head[a:b] != seg:
                return None
        try:
            rid = msgpack.unpackb(head[self.prefix :])
        except Exception:
            return None
        if type(rid) is not int:
            return None
        values = [_F64.unpack_from(head, a)[0] if f else head[a:b] for a, b, f in self.slots]
        return rid, values if self.perm is None else [values[k] for k in self.perm]

    def write(self, values: Sequence[Any], rid: int) -> bytes | None:
        """The bytes of this layout's message with new slot values (floats, and bytes of each array's
        length) and id; None where a value does not fit its slot."""
        if self.perm is not None:
            values = [values[i] for i in sorted(range(len(values)), key=self.perm.__getitem__)]
        out = [self.pieces[0]]
        for (a, b, is_float), v, seg in zip(self.slots, values, self.pieces[1:], strict=True):
            if is_float:
                if type(v) is not float:
                    return None
                out.append(_F64.pack(v))
            elif type(v) is not bytes or len(v) != b - a:
                return None
            else:
                out.append(v)
            out.append(seg)
        out.append(msgpack.packb(rid))
        return b"".join(out)
