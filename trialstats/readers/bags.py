"""ROS bags: one trial per ROS 1 ``.bag``, ROS 2 bag folder (sqlite3 or MCAP storage) or bare
``.mcap`` file, read with ``rosbags`` (pure Python, no ROS installation; ``pip install
'trialstats[ros]'``).

``[logs.topics]`` maps each trial column to ``{ topic, field, scale, offset }`` (value = field x
scale + offset); ``field`` is a dotted path with list indices, a quaternion field takes
``angle = "yaw" | "pitch" | "roll"`` (degrees), a vector field (x, y, z) gives its length, and
``speed = { from = "path" }`` differentiates the positions. ``[logs] clock`` picks the time of
each message: its ``header.stamp`` or the bag's receive (log) time. The trial's samples are the
messages of the topic mapped to ``x``; every other column is resampled onto their times, linearly
(a flag such as ``rollover``: the last value), and the trial is cut to the span that the
required columns (x, y, steer) all cover, so no value is extrapolated.
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from trialstats.errors import InputError, UsageError
from trialstats.readers.spec import LogsSpec, TopicMap

BAG_METADATA = "metadata.yaml"
#: columns resampled by holding the last value (0/1 flags) rather than linearly
FLAG_COLUMNS = frozenset({"rollover"})
REQUIRED = ("x", "y", "steer")
_TOKEN = re.compile(r"([A-Za-z_][A-Za-z0-9_]*)|\[(\d+)\]")
_PATH = re.compile(r"[A-Za-z_]\w*(\[\d+\])*(\.[A-Za-z_]\w*(\[\d+\])*)*")


def require_rosbags() -> None:
    """Raise a usage error saying how to install ``rosbags`` when it is missing."""
    try:
        import rosbags.highlevel  # noqa: F401
    except ImportError:
        raise UsageError("reading ROS bags needs the optional dependency 'rosbags': "
                         "pip install 'trialstats[ros]' (or pip install rosbags)") from None


def is_bag_folder(path: str | Path) -> bool:
    """True for a ROS 2 bag folder (a folder with a ``metadata.yaml``)."""
    return (Path(path) / BAG_METADATA).is_file()


def parse_field(text: str) -> tuple[str | int, ...]:
    """``'pose.pose.position.x'`` -> ``('pose', 'pose', 'position', 'x')``; ``'axes[0]'`` ->
    ``('axes', 0)``. Raises ValueError for a malformed path.

    >>> parse_field("axes[0]"), parse_field("status.control.steer")
    (('axes', 0), ('status', 'control', 'steer'))
    """
    if not _PATH.fullmatch(text):
        raise ValueError(text)
    out: list[str | int] = []
    for m in _TOKEN.finditer(text):
        out.append(m.group(1) if m.group(1) else int(m.group(2)))
    return tuple(out)


def _fields_of(obj: Any) -> str:
    names = getattr(obj, "__dataclass_fields__", None)
    if names:
        return ", ".join(n for n in names if n != "__msgtype__")
    if hasattr(obj, "__len__"):
        return f"a list of length {len(obj)}"
    return f"a {type(obj).__name__} value"


class _Extract:
    """Reads one column's raw value from each message of a topic."""

    def __init__(self, column: str, tmap: TopicMap, path: Path) -> None:
        self.column, self.tmap, self.path = column, tmap, path
        try:
            self.tokens = parse_field(tmap.field)
        except ValueError:
            raise InputError(f"{path}: logs.topics.{column}: field '{tmap.field}' is not a "
                             "field path (expected names and [index], e.g. "
                             "pose.pose.position.x or axes[0])") from None
        #: the raw values: a list (message by message) or an array (the numpy reader)
        self.values: Any = []
        self.kind: str | None = None

    def _fail(self, what: str) -> InputError:
        return InputError(f"{self.path}: topic '{self.tmap.topic}': field '{self.tmap.field}' "
                          f"(logs.topics.{self.column}): {what}")

    def take(self, msg: Any) -> None:
        obj = msg
        for depth, tok in enumerate(self.tokens):
            try:
                obj = obj[tok] if isinstance(tok, int) else getattr(obj, tok)
            except (AttributeError, IndexError, TypeError, KeyError):
                where = ".".join(str(t) for t in self.tokens[:depth]) or "the message"
                raise self._fail(f"no '{tok}' in {where} (it has: {_fields_of(obj)})") from None
        if self.kind is None:
            self.kind = self._kind_of(obj)
        if self.kind == "quat":
            self.values.append((obj.x, obj.y, obj.z, obj.w))
        elif self.kind == "vector":
            self.values.append((obj.x, obj.y, obj.z))
        else:
            self.values.append(obj)

    def _kind_of(self, obj: Any) -> str:
        is_quat = all(hasattr(obj, a) for a in "xyzw")
        if self.tmap.angle is not None:
            if not is_quat:
                raise self._fail(f"angle = '{self.tmap.angle}' needs a quaternion (x, y, z, w) "
                                 f"field; this one has: {_fields_of(obj)}")
            return "quat"
        if is_quat:
            raise self._fail("a quaternion: set angle = \"yaw\", \"pitch\" or \"roll\"")
        if all(hasattr(obj, a) for a in "xyz"):
            return "vector"
        if isinstance(obj, bool | int | float | np.number | np.bool_):
            return "number"
        raise self._fail(f"expected a number, a vector or a quaternion, got {_fields_of(obj)}")

    def finish(self, stamps: np.ndarray) -> np.ndarray:
        if self.kind == "quat":
            q = np.asarray(self.values, dtype=float).reshape(-1, 4)
            if q.shape[0] == 0:
                return np.zeros(0)
            norm = np.linalg.norm(q, axis=1)
            bad = ~(norm > 0) | ~np.isfinite(norm)
            if bad.any():
                i = int(np.flatnonzero(bad)[0])
                raise self._fail(f"message {i} (t = {stamps[i]:.9g} s): quaternion of zero "
                                 "length (or not finite), expected a rotation")
            from scipy.spatial.transform import Rotation

            # intrinsic z-y'-x'' (yaw, pitch, roll), the ROS convention (REP 103)
            yaw, pitch, roll = Rotation.from_quat(q / norm[:, None]).as_euler("ZYX",
                                                                             degrees=True).T
            raw = {"yaw": yaw, "pitch": pitch, "roll": roll}[self.tmap.angle or "yaw"]
        elif self.kind == "vector":
            raw = np.linalg.norm(np.asarray(self.values, dtype=float).reshape(-1, 3), axis=1)
        else:
            raw = np.asarray(self.values, dtype=float)
        if (self.tmap.scale, self.tmap.offset) == (1.0, 0.0):
            return raw
        return raw * self.tmap.scale + self.tmap.offset


def _stamp_ns(msg: Any, topic: str, path: Path) -> int:
    try:
        stamp = msg.header.stamp
    except AttributeError:
        raise InputError(f"{path}: topic '{topic}' has no header (clock = \"header\" needs "
                         "header.stamp; use clock = \"receive\" for header-less messages)") \
            from None
    sec = getattr(stamp, "sec", None)
    if sec is None:  # ROS 1 time: secs, nsecs
        return int(stamp.secs) * 1_000_000_000 + int(stamp.nsecs)
    return int(sec) * 1_000_000_000 + int(stamp.nanosec)


def _open(path: Path) -> Any:
    from rosbags.highlevel import AnyReader

    return AnyReader([path])


def read_bag_columns(path: str | Path, spec: LogsSpec) -> dict[str, Any]:
    """The trial columns of one bag as Arrow arrays, on the times of the topic of ``x``.

    Raises :class:`~trialstats.errors.InputError` for an unreadable bag, a missing topic (naming
    the topics the bag has), a field that does not exist (naming the fields that do), a zero
    quaternion, or no time span shared by x, y and steer.
    """
    import pyarrow as pa

    require_rosbags()
    path = Path(path)
    by_topic: dict[str, list[_Extract]] = {}
    for column, tmap in spec.topics.items():
        if not tmap.from_path:
            by_topic.setdefault(tmap.topic, []).append(_Extract(column, tmap, path))
    try:
        reader = _open(path)
        reader.open()
    except Exception as exc:  # rosbags raises several error types for a broken file
        if isinstance(exc, InputError):
            raise
        raise InputError(f"{path}: not a readable ROS bag ({type(exc).__name__}: "
                         f"{_first_line(exc)})") from None
    stamps: dict[str, np.ndarray] = {}
    try:
        have = sorted({c.topic for c in reader.connections})
        conns = [c for c in reader.connections if c.topic in by_topic]
        for topic, extracts in by_topic.items():
            if not any(c.topic == topic for c in conns):
                raise InputError(f"{path}: no topic '{topic}' (logs.topics."
                                 f"{extracts[0].column}); the bag has: "
                                 f"{', '.join(have) or 'no topics'}")
        raws: dict[str, list[bytes]] = {topic: [] for topic in by_topic}
        log_ns: dict[str, list[int]] = {topic: [] for topic in by_topic}
        types: dict[str, str] = {}
        try:
            for conn, t_ns, raw in reader.messages(connections=conns):
                raws[conn.topic].append(raw)
                log_ns[conn.topic].append(t_ns)
                if types.setdefault(conn.topic, conn.msgtype) != conn.msgtype:
                    raise InputError(f"{path}: topic '{conn.topic}' has two message types "
                                     f"({types[conn.topic]}, {conn.msgtype})")
        except InputError:
            raise
        except Exception as exc:  # a truncated chunk
            raise InputError(f"{path}: cannot read the bag's messages ({type(exc).__name__}: "
                             f"{_first_line(exc)})") from None
        header = spec.clock == "header"
        for topic, extracts in by_topic.items():
            msgtype = types.get(topic, "")
            # numpy over all messages of the topic at once; where that cannot be sure of the
            # layout, rosbags' deserializer message by message
            stamp_ns = _fast(raws[topic], msgtype, reader.typestore, extracts, header,
                             ros1=not reader.is2)
            if stamp_ns is None:
                stamp_ns = _slow(path, topic, raws[topic], msgtype, reader, extracts, header)
            stamps[topic] = stamp_ns if header else np.asarray(log_ns[topic], dtype=np.int64)
    finally:
        reader.close()
    return _assemble(path, spec, by_topic, stamps, pa)


def _fast(raws: list[bytes], msgtype: str, typestore: Any, extracts: list[_Extract],
          header: bool, ros1: bool = False) -> np.ndarray | None:
    """Fill the extracts of one topic with trialstats.readers.cdr; returns the header stamps
    (ns; empty unless ``header``), or None where the fast path does not apply."""
    from trialstats.readers.cdr import Unsupported, leaf_kind, read_fields

    if not raws:
        return None
    try:
        leaves: dict[_Extract, tuple[str, list[tuple[str | int, ...]]]] = {
            ex: leaf_kind(typestore, msgtype, ex.tokens) for ex in extracts}
        want = [leaf for _, paths in leaves.values() for leaf in paths]
        stamp_paths: list[tuple[str | int, ...]] = [("header", "stamp", "sec"),
                                                    ("header", "stamp", "nanosec")]
        got = read_fields(raws, msgtype, typestore, want + (stamp_paths if header else []),
                          ros1=ros1)
    except (Unsupported, KeyError):  # KeyError: a type the typestore does not define
        return None
    for ex, (kind, paths) in leaves.items():
        if (ex.tmap.angle is not None) != (kind == "quat"):
            return None  # the slow path words the error
        ex.kind = kind
        ex.values = np.column_stack([got[p] for p in paths]) if kind != "number" \
            else got[paths[0]]
    if not header:
        return np.zeros(0, dtype=np.int64)
    return (got[stamp_paths[0]].astype(np.int64) * 1_000_000_000
            + got[stamp_paths[1]].astype(np.int64))


def _slow(path: Path, topic: str, raws: list[bytes], msgtype: str, reader: Any,
          extracts: list[_Extract], header: bool) -> np.ndarray:
    """Deserialize each message with rosbags and fill the extracts; the header stamps (ns)."""
    out: list[int] = []
    deserialize = reader.deserialize
    for ex in extracts:
        ex.kind, ex.values = None, []
    for raw in raws:
        try:
            msg = deserialize(raw, msgtype)
        except Exception as exc:  # a message that does not decode
            raise InputError(f"{path}: topic '{topic}': a message does not decode "
                             f"({type(exc).__name__}: {_first_line(exc)})") from None
        if header:
            out.append(_stamp_ns(msg, topic, path))
        for ex in extracts:
            ex.take(msg)
    return np.asarray(out, dtype=np.int64)


def _assemble(path: Path, spec: LogsSpec, by_topic: dict[str, list[_Extract]],
              stamps: dict[str, np.ndarray], pa: Any) -> dict[str, Any]:
    series: dict[str, tuple[np.ndarray, np.ndarray]] = {}
    for topic, extracts in by_topic.items():
        ns = np.asarray(stamps[topic], dtype=np.int64)
        if ns.size == 0:
            raise InputError(f"{path}: topic '{topic}' has no messages "
                             f"(logs.topics.{extracts[0].column})")
        # messages arrive in receive order; header stamps need not: put them in time order
        order = np.argsort(ns, kind="stable")
        t = ns[order] * 1e-9
        for ex in extracts:
            series[ex.column] = (t, ex.finish(ns * 1e-9)[order])
    t_base = series["x"][0]
    lo = max(series[c][0][0] for c in REQUIRED)
    hi = min(series[c][0][-1] for c in REQUIRED)
    keep = (t_base >= lo) & (t_base <= hi)
    if keep.sum() < 2:
        raise InputError(f"{path}: the topics of x, y and steer share no time span with two "
                         f"samples of '{spec.topics['x'].topic}' (x from {t_base[0]:.9g} to "
                         f"{t_base[-1]:.9g} s, shared span {lo:.9g} to {hi:.9g} s)")
    t = t_base[keep]
    out = {"t": t}
    x_topic = spec.topics["x"].topic
    for column, (ts, vs) in series.items():
        if spec.topics[column].topic == x_topic:
            out[column] = vs[keep]
        elif column in FLAG_COLUMNS:
            idx = np.searchsorted(ts, t, side="right") - 1
            out[column] = np.where(idx >= 0, vs[np.maximum(idx, 0)], np.nan)
        else:
            out[column] = np.interp(t, ts, vs, left=np.nan, right=np.nan)
    if spec.frame == "unreal":  # a bag of CARLA's own world coordinates (not the ROS bridge)
        out["y"] = -out["y"]
    if "speed" in spec.topics and spec.topics["speed"].from_path:
        out["speed"] = _path_speed(t, out["x"], out["y"])
    return {k: pa.array(v, type=pa.float64()) for k, v in out.items()}


def _path_speed(t: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Speed along the path (m/s): second-order central differences of x and y in time."""
    if t.size < 2:
        return np.full(t.size, np.nan)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.hypot(np.gradient(x, t), np.gradient(y, t))


def _first_line(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    return text[0] if text else type(exc).__name__


def collapse_bag_folders(files: Sequence[Path]) -> tuple[list[Path], set[Path]]:
    """Replace the files inside ROS 2 bag folders by the folders themselves.

    Returns the new list (sorted as the input, each folder where its first file was) and the set
    of bag folders. A folder is a bag when it holds ``metadata.yaml``.
    """
    folders = {p.parent for p in files if p.name == BAG_METADATA}
    if not folders:
        return list(files), set()
    out: list[Path] = []
    seen: set[Path] = set()
    for p in files:
        bag = next((f for f in (p.parent, *p.parents) if f in folders), None)
        if bag is None:
            out.append(p)
        elif bag not in seen:
            seen.add(bag)
            out.append(bag)
    return out, folders
