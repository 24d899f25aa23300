"""Numeric fields of many ROS messages at once, without deserializing each message.

rosbags deserializes one message into nested Python objects at a time, which costs about three
times as long as reading the bag (benchmarks/bench_bags.py); the trial needs only a few numbers
of each message. This walks the message definition (from rosbags' typestore) once for all the
messages of a topic, keeping each message's read position in a numpy array, and gathers the
wanted fields with numpy. It covers what pose and control messages are made of (primitives,
strings, nested messages, fixed arrays, sequences of primitives); anything else -- a big-endian
message, a sequence of messages before a wanted field, an index past a sequence's end, a
truncated message -- raises :class:`Unsupported`, and the caller falls back to rosbags'
deserializer, which is also where user-facing errors (a missing field) come from.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

#: CDR primitive types: numpy dtype (little-endian) and size, which is also the alignment
PRIMITIVES = {
    "bool": ("u1", 1), "byte": ("u1", 1), "char": ("u1", 1), "octet": ("u1", 1),
    "int8": ("i1", 1), "uint8": ("u1", 1), "int16": ("<i2", 2), "uint16": ("<u2", 2),
    "int32": ("<i4", 4), "uint32": ("<u4", 4), "int64": ("<i8", 8), "uint64": ("<u8", 8),
    "float32": ("<f4", 4), "float64": ("<f8", 8),
}
_BASE, _NAME, _ARRAY, _SEQUENCE = 1, 2, 3, 4  # rosbags' Nodetype values

Path_ = tuple[str | int, ...]


class Unsupported(Exception):
    """The fast path cannot read these messages; deserialize them one by one instead."""


class _Done(Exception):
    pass


def leaf_kind(typestore: Any, msgtype: str, tokens: Path_) -> tuple[str, list[Path_]]:
    """What ``tokens`` points at in ``msgtype``: ``('number', [path])``, ``('vector', [.x, .y,
    .z])`` or ``('quat', [.x, .y, .z, .w])``; Unsupported for anything else (a string, a field
    that does not exist: the slow path words that error)."""
    desc: Any = (_NAME, msgtype)
    for tok in tokens:
        node = int(desc[0])
        if isinstance(tok, int):
            if node not in (_ARRAY, _SEQUENCE):
                raise Unsupported
            desc = desc[1][0]
            continue
        if node != _NAME:
            raise Unsupported
        fields = dict(typestore.fielddefs[desc[1]][1])
        if tok not in fields:
            raise Unsupported
        desc = fields[tok]
    node = int(desc[0])
    if node == _BASE and desc[1][0] in PRIMITIVES:
        return "number", [tokens]
    if node == _NAME:
        names = [n for n, _ in typestore.fielddefs[desc[1]][1]]
        for kind, axes in (("quat", "xyzw"), ("vector", "xyz")):
            if set(axes) <= set(names) and (kind == "quat" or "w" not in names):
                return kind, [(*tokens, a) for a in axes]
    raise Unsupported


def read_fields(raws: Sequence[bytes], msgtype: str, typestore: Any,
                paths: Sequence[Path_], ros1: bool = False) -> dict[Path_, np.ndarray]:
    """The primitive fields ``paths`` of every message in ``raws`` (CDR, little-endian), as
    float64 arrays. Raises :class:`Unsupported` where it cannot be sure of the layout.

    ``ros1``: the messages are ROS 1 serialized instead (little-endian, packed: no
    encapsulation header and no alignment; a string's length counts its bytes, as in CDR,
    where it includes the final NUL).

    >>> from rosbags.typesys import Stores, get_typestore
    >>> ts = get_typestore(Stores.ROS2_HUMBLE)
    >>> T = ts.types
    >>> msg = T["geometry_msgs/msg/PointStamped"](header=T["std_msgs/msg/Header"](
    ...     stamp=T["builtin_interfaces/msg/Time"](sec=3, nanosec=5), frame_id="map"),
    ...     point=T["geometry_msgs/msg/Point"](x=1.5, y=-2.0, z=0.0))
    >>> raw = ts.serialize_cdr(msg, "geometry_msgs/msg/PointStamped")
    >>> out = read_fields([raw, raw], "geometry_msgs/msg/PointStamped", ts,
    ...                   [("header", "stamp", "sec"), ("point", "y")])
    >>> out[("point", "y")].tolist(), out[("header", "stamp", "sec")].tolist()
    ([-2.0, -2.0], [3.0, 3.0])
    """
    n = len(raws)
    if n == 0:
        return {p: np.zeros(0) for p in paths}
    lengths = np.fromiter(map(len, raws), dtype=np.int64, count=n)
    starts = np.zeros(n, dtype=np.int64)
    np.cumsum(lengths[:-1], out=starts[1:])
    ends = starts + lengths
    buf = np.frombuffer(b"".join(raws), dtype=np.uint8)
    if ros1:
        origin = starts
    elif (lengths < 4).any() or not ((buf[starts] == 0) & (buf[starts + 1] == 1)).all():
        raise Unsupported  # not CDR little-endian
    else:
        origin = starts + 4  # CDR aligns relative to the end of the encapsulation header
    wanted = set(paths)
    out: dict[Path_, np.ndarray] = {}
    pos = origin.copy()

    def align(p: np.ndarray, a: int) -> np.ndarray:
        return p if a == 1 or ros1 else origin + (p - origin + a - 1) // a * a

    def gather(p: np.ndarray, dtype: str, size: int) -> np.ndarray:
        if (p + size > ends).any():
            raise Unsupported  # a truncated message
        idx = p[:, None] + np.arange(size)
        return buf[idx].view(dtype).reshape(n).astype(np.float64)

    def field(desc: Any, path: Path_) -> None:
        nonlocal pos
        node = int(desc[0])
        if node == _NAME:
            for name, sub in typestore.fielddefs[desc[1]][1]:
                field(sub, (*path, name))
            return
        if node == _BASE:
            typ = desc[1][0]
            if typ == "string":
                pos = align(pos, 4)
                pos = pos + 4 + gather(pos, "<u4", 4).astype(np.int64)
                if path in wanted:
                    raise Unsupported
            elif typ in PRIMITIVES:
                dtype, size = PRIMITIVES[typ]
                pos = align(pos, size)
                if path in wanted:
                    out[path] = gather(pos, dtype, size)
                pos = pos + size
            else:
                raise Unsupported
        elif node in (_ARRAY, _SEQUENCE):
            sub, length = desc[1]
            if node == _SEQUENCE:
                pos = align(pos, 4)
                count = gather(pos, "<u4", 4).astype(np.int64)
                pos = pos + 4
            else:
                count = np.full(n, length, dtype=np.int64)
            elem = sub[1][0] if int(sub[0]) == _BASE else None
            if elem in PRIMITIVES:
                dtype, size = PRIMITIVES[elem]
                aligned = align(pos, size)
                # whether an empty sequence pads to its element size is not worth betting on
                if ((count == 0) & (aligned != pos)).any():
                    raise Unsupported
                pos = aligned
                for w in wanted:
                    if len(w) == len(path) + 1 and w[:-1] == path:
                        i = w[-1]
                        if not isinstance(i, int) or (count <= i).any():
                            raise Unsupported
                        out[w] = gather(pos + i * size, dtype, size)
                pos = pos + count * size
            elif node == _ARRAY:
                for i in range(length):
                    field(sub, (*path, i))
            else:
                raise Unsupported  # a sequence of strings or messages: lengths vary per item
        else:
            raise Unsupported
        if wanted <= out.keys():
            raise _Done

    try:
        field((_NAME, msgtype), ())
    except _Done:
        pass
    if not wanted <= out.keys():
        raise Unsupported
    return out
