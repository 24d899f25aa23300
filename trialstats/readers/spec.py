"""The protocol's ``[logs]`` table: where trial identity comes from and how foreign logs map.

Parsed by :func:`parse_logs` (called from :func:`trialstats.protocol.parse_protocol`); every key
is documented in ``docs/protocol.md``. Kept apart from ``protocol.py`` so that the readers and the
protocol share the dataclasses without importing each other.

>>> spec = parse_logs({"columns": {"t": {"column": "timestamp_ms", "scale": 0.001}, "x": "X",
...                                "y": "Y", "steer": {"column": "wheel", "scale": 450}}},
...                   "p.toml", Path("."))
>>> spec.kind, spec.columns["t"]
('table', ColumnMap(column='timestamp_ms', scale=0.001, offset=0.0))
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from trialstats.errors import UsageError

#: the trial columns a mapping may fill (those ``read_log_arrays`` knows, plus the engine's third
#: axis ``z`` that the y-up frames put on the ground plane)
LOG_COLUMNS = ("t", "x", "y", "steer", "speed", "throttle", "brake", "steer_applied", "roll",
               "rollover")
#: engine frame -> trialstats' right-handed, z-up ground plane (x, y)
FRAMES = {
    "none": "x, y as logged (right-handed, z up: ROS, BeamNG, OpenDRIVE)",
    "unreal": "x, -y (Unreal / CARLA world: left-handed, z up)",
    "unity": "x, z (Unity: left-handed, y up, z forward)",
    "opengl": "x, -z (OpenGL / jMonkeyEngine / OpenDS: right-handed, y up, z backward)",
}
CLOCKS = ("header", "receive")
ANGLES = ("yaw", "pitch", "roll")
GAZE_FORMATS = ("native", "tobii", "pupil_scene", "pupil_surface")
TIME_UNITS = {"s": 1.0, "ms": 1e-3, "us": 1e-6, "ns": 1e-9}


@dataclass(frozen=True)
class ColumnMap:
    """One trial column of a mapped table: value = raw[column] x scale + offset."""

    column: str
    scale: float = 1.0
    offset: float = 0.0


@dataclass(frozen=True)
class TopicMap:
    """One trial column of a ROS bag: value = field of the topic's messages x scale + offset.

    ``field`` is a dotted path with list indices (``pose.pose.position.x``, ``axes[0]``); a
    quaternion field needs ``angle`` (yaw, pitch or roll, in degrees); a vector field (x, y, z)
    gives its length (speed from ``twist.twist.linear``). ``from_path`` (speed only): the speed
    along the resampled positions instead of a topic.
    """

    topic: str = ""
    field: str = ""
    scale: float = 1.0
    offset: float = 0.0
    angle: str | None = None
    from_path: bool = False


@dataclass(frozen=True)
class GazeSpec:
    """How gaze companions are read and put in normalised screen coordinates."""

    format: str = "native"
    #: the screen (Tobii) or scene-camera image (Pupil scene) size in pixels
    screen_px: tuple[float, float] | None = None
    #: the unit of a timestamp column whose header names none (Tobii's bare "Recording timestamp")
    time_unit: str | None = None
    #: seconds added to the gaze clock to put it on the log's clock
    time_offset_s: float = 0.0
    decimal: str = "."
    #: Pupil surface coordinates: where (0, 0) is
    origin: str | None = None


@dataclass(frozen=True)
class LogsSpec:
    """The ``[logs]`` table (all optional; the default reads trialstats' own format)."""

    manifest: Path | None = None
    clock: str = "header"
    delimiter: str | None = None
    decimal: str = "."
    skip_lines: int = 0
    comment: str | None = None
    header: bool = True
    names: tuple[str, ...] = ()
    frame: str = "none"
    preset: str | None = None
    #: mapped table columns (the preset's, overridden by ``[logs.columns]``), plus ``z``
    columns: dict[str, ColumnMap] = field(default_factory=dict)
    topics: dict[str, TopicMap] = field(default_factory=dict)
    gaze: GazeSpec = field(default_factory=GazeSpec)

    @property
    def kind(self) -> str:
        """``'native'`` (trialstats' columns), ``'table'`` (mapped columns) or ``'bag'``."""
        if self.topics:
            return "bag"
        return "table" if self.columns else "native"

    @property
    def trial_suffixes(self) -> tuple[str, ...]:
        """File suffixes that are trials under this protocol, longest first."""
        if self.kind == "bag":
            return (".bag", ".mcap")
        if self.kind == "table":
            return (".csv.gz", ".parquet", ".csv", ".tsv", ".txt")
        return (".csv.gz", ".parquet", ".csv")


#: documented presets (docs/log-format.md, "Mapped tables"): table options and column maps
PRESETS: dict[str, dict[str, Any]] = {
    # the CSV written by the CARLA Python-client recipe in docs/log-format.md
    "carla_client": {
        "frame": "unreal",
        "columns": {
            "t": {"column": "sim_time_s"},
            "x": {"column": "x_m"},
            "y": {"column": "y_m"},
            "steer": {"column": "steer", "scale": 450.0},
            "speed": {"column": "speed_mps"},
            "throttle": {"column": "throttle"},
            "brake": {"column": "brake"},
        },
    },
    # OpenDS carData.txt (eu.opends.analyzer.DataWriter): four preamble lines, then
    # time(ms):x:y:z:rot x:rot y:rot z:rot w:speed(km/h):steering wheel[-1,1]:gas:brake:engine on
    "opends": {
        "delimiter": ":",
        "skip_lines": 4,
        "header": False,
        "names": ["time_ms", "pos_x", "pos_y", "pos_z", "rot_x", "rot_y", "rot_z", "rot_w",
                  "speed_kmh", "steering_wheel", "gas_pedal", "brake_pedal", "engine_on"],
        "frame": "opengl",
        "columns": {
            "t": {"column": "time_ms", "scale": 0.001},
            "x": {"column": "pos_x"},
            "z": {"column": "pos_z"},
            "steer": {"column": "steering_wheel", "scale": 450.0},
            "speed": {"column": "speed_kmh", "scale": 1 / 3.6},
            "throttle": {"column": "gas_pedal"},
            "brake": {"column": "brake_pedal"},
        },
    },
    # BeamNG.tech's vehicle stats logger (LogVehicleStats app), "General" module CSV
    "beamng": {
        "frame": "none",
        "columns": {
            "t": {"column": "time"},
            "x": {"column": "vehicle x-position"},
            "y": {"column": "vehicle y-position"},
            "steer": {"column": "rotation of the steering wheel"},
            "speed": {"column": "velocity (m/s)"},
            "throttle": {"column": "throttle"},
            "brake": {"column": "brake"},
            "roll": {"column": "roll (radians)", "scale": 180 / math.pi},
        },
    },
}


def _err(where: str, key: str, expected: str) -> UsageError:
    return UsageError(f"{where}: key '{key}': expected {expected}")


def _number(value: Any, where: str, key: str) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise _err(where, key, "a finite number")
    return float(value)


def _check_keys(table: dict[str, Any], allowed: set[str], where: str, prefix: str) -> None:
    for key in table:
        if key not in allowed:
            raise UsageError(f"{where}: unknown key '{prefix}{key}' "
                             f"(known: {', '.join(sorted(allowed))})")


def _column_maps(raw: Any, where: str, key: str) -> dict[str, ColumnMap]:
    if not isinstance(raw, dict):
        raise _err(where, key, "a table of { column, scale, offset } tables")
    out = {}
    for name, spec in raw.items():
        k = f"{key}.{name}"
        if name not in (*LOG_COLUMNS, "z"):
            raise UsageError(f"{where}: unknown key '{k}' (known: "
                             f"{', '.join(sorted((*LOG_COLUMNS, 'z')))})")
        if isinstance(spec, str) and spec:
            spec = {"column": spec}
        if not isinstance(spec, dict):
            raise _err(where, k, "{ column = \"name\", scale = 1.0, offset = 0.0 }")
        _check_keys(spec, {"column", "scale", "offset"}, where, f"{k}.")
        column = spec.get("column")
        if not isinstance(column, str) or not column:
            raise _err(where, f"{k}.column", "the source column's name (a non-empty string)")
        out[name] = ColumnMap(column, _number(spec.get("scale", 1.0), where, f"{k}.scale"),
                              _number(spec.get("offset", 0.0), where, f"{k}.offset"))
    return out


def _topic_maps(raw: Any, where: str) -> dict[str, TopicMap]:
    if not isinstance(raw, dict):
        raise _err(where, "logs.topics", "a table of { topic, field, scale, offset } tables")
    out = {}
    for name, spec in raw.items():
        k = f"logs.topics.{name}"
        if name not in LOG_COLUMNS or name == "t":
            known = ", ".join(c for c in LOG_COLUMNS if c != "t")
            raise UsageError(f"{where}: unknown key '{k}' (known: {known}; the time is the "
                             f"stamps of the topic of x)")
        if not isinstance(spec, dict):
            raise _err(where, k, "{ topic = \"/name\", field = \"a.b[0]\", scale, offset }")
        _check_keys(spec, {"topic", "field", "scale", "offset", "angle", "from"}, where, f"{k}.")
        if "from" in spec:
            if name != "speed" or spec["from"] != "path" or set(spec) != {"from"}:
                raise _err(where, f"{k}.from", "'path', alone, and only for speed")
            out[name] = TopicMap(from_path=True)
            continue
        topic, fld = spec.get("topic"), spec.get("field")
        if not isinstance(topic, str) or not topic:
            raise _err(where, f"{k}.topic", "a topic name such as \"/odom\"")
        if not isinstance(fld, str) or not fld:
            raise _err(where, f"{k}.field", "a field path such as \"pose.pose.position.x\"")
        angle = spec.get("angle")
        if angle is not None and angle not in ANGLES:
            raise _err(where, f"{k}.angle", f"one of {list(ANGLES)} (of a quaternion field)")
        out[name] = TopicMap(topic, fld, _number(spec.get("scale", 1.0), where, f"{k}.scale"),
                             _number(spec.get("offset", 0.0), where, f"{k}.offset"), angle)
    for need in ("x", "y", "steer"):
        if need not in out:
            raise UsageError(f"{where}: [logs.topics] needs '{need}' (required: x, y, steer)")
    if out["x"].from_path or out["y"].from_path:
        raise _err(where, "logs.topics.x", "a topic")
    return out


def _parse_gaze(raw: Any, where: str) -> GazeSpec:
    if raw is None:
        return GazeSpec()
    if not isinstance(raw, dict):
        raise _err(where, "logs.gaze", "a table")
    _check_keys(raw, {"format", "screen_px", "time_unit", "time_offset_s", "decimal", "origin"},
                where, "logs.gaze.")
    fmt = raw.get("format", "native")
    if fmt not in GAZE_FORMATS:
        raise _err(where, "logs.gaze.format", f"one of {list(GAZE_FORMATS)}")
    screen = raw.get("screen_px")
    if screen is not None:
        if (not isinstance(screen, list) or len(screen) != 2
                or any(_number(v, where, "logs.gaze.screen_px") <= 0 for v in screen)):
            raise _err(where, "logs.gaze.screen_px", "[width, height] in pixels, both > 0")
        screen = (float(screen[0]), float(screen[1]))
    elif fmt in ("tobii", "pupil_scene"):
        raise UsageError(f"{where}: format '{fmt}' needs 'logs.gaze.screen_px' "
                         f"([width, height] in pixels)")
    unit = raw.get("time_unit")
    if unit is not None and unit not in TIME_UNITS:
        raise _err(where, "logs.gaze.time_unit", f"one of {list(TIME_UNITS)}")
    decimal = raw.get("decimal", ".")
    if decimal not in (".", ","):
        raise _err(where, "logs.gaze.decimal", "'.' or ','")
    origin = raw.get("origin")
    if fmt == "pupil_surface" and origin not in ("top-left", "bottom-left"):
        raise _err(where, "logs.gaze.origin", "'top-left' or 'bottom-left' (where your Pupil "
                   "export puts (0, 0) of the surface; required for pupil_surface)")
    if fmt != "pupil_surface" and origin is not None:
        raise _err(where, "logs.gaze.origin", "nothing (only for format 'pupil_surface')")
    offset = _number(raw.get("time_offset_s", 0.0), where, "logs.gaze.time_offset_s")
    return GazeSpec(fmt, screen, unit, offset, decimal, origin)


def parse_logs(raw: Any, where: str, base: Path) -> LogsSpec:
    """Parse the ``[logs]`` table; ``base`` (the protocol's folder) resolves ``manifest``."""
    if raw is None:
        return LogsSpec()
    if not isinstance(raw, dict):
        raise _err(where, "logs", "a table")
    allowed = {"manifest", "clock", "delimiter", "decimal", "skip_lines", "comment", "header",
               "names", "frame", "preset", "columns", "topics", "gaze"}
    _check_keys(raw, allowed, where, "logs.")
    preset_name = raw.get("preset")
    preset: dict[str, Any] = {}
    if preset_name is not None:
        if preset_name not in PRESETS:
            raise _err(where, "logs.preset", f"one of {sorted(PRESETS)}")
        preset = PRESETS[preset_name]
    if "topics" in raw and ("columns" in raw or preset_name is not None):
        raise UsageError(f"{where}: [logs] has both 'topics' (ROS bags) and 'columns'/'preset' "
                         f"(tables); a protocol reads one kind of log")
    opt = {**{k: v for k, v in preset.items() if k != "columns"}, **raw}
    manifest = None
    if "manifest" in raw:
        name = raw["manifest"]
        if not isinstance(name, str) or not name:
            raise _err(where, "logs.manifest", "a file name (relative to the protocol file)")
        manifest = (base / name).resolve()
        if not manifest.is_file():
            raise _err(where, "logs.manifest", f"an existing file (no {manifest})")
    clock = opt.get("clock", "header")
    if clock not in CLOCKS:
        raise _err(where, "logs.clock", f"one of {list(CLOCKS)}")
    delimiter = opt.get("delimiter")
    if delimiter is not None and (not isinstance(delimiter, str) or len(delimiter) != 1):
        raise _err(where, "logs.delimiter", "one character, such as \",\", \";\" or \"\\t\"")
    decimal = opt.get("decimal", ".")
    if decimal not in (".", ","):
        raise _err(where, "logs.decimal", "'.' or ','")
    if decimal == "," and delimiter in (None, ","):
        raise _err(where, "logs.delimiter", "a delimiter other than ',' when decimal = ','")
    skip = opt.get("skip_lines", 0)
    if isinstance(skip, bool) or not isinstance(skip, int) or skip < 0:
        raise _err(where, "logs.skip_lines", "an integer >= 0 (lines before the header)")
    comment = opt.get("comment")
    if comment is not None and (not isinstance(comment, str) or len(comment) != 1):
        raise _err(where, "logs.comment", "one character, such as \"#\"")
    header = opt.get("header", True)
    if not isinstance(header, bool):
        raise _err(where, "logs.header", "true or false")
    names = opt.get("names", [])
    if (not isinstance(names, list) or not all(isinstance(n, str) and n for n in names)
            or len(set(names)) != len(names)):
        raise _err(where, "logs.names", "a list of distinct column names")
    if not header and not names:
        raise UsageError(f"{where}: 'logs.header = false' needs 'logs.names' (the columns)")
    if header and names:
        raise _err(where, "logs.names", "nothing when the file has a header line "
                   "(set header = false)")
    frame = opt.get("frame", "none")
    if frame not in FRAMES:
        raise _err(where, "logs.frame", f"one of {list(FRAMES)}")
    columns: dict[str, ColumnMap] = {}
    if preset or "columns" in raw:
        columns = _column_maps(preset.get("columns", {}), where, "logs.preset")
        columns.update(_column_maps(raw.get("columns", {}), where, "logs.columns"))
        ground = ("x", "z") if frame in ("unity", "opengl") else ("x", "y")
        for need in ("t", *ground, "steer"):
            if need not in columns:
                raise UsageError(f"{where}: [logs.columns] needs '{need}' (frame '{frame}' "
                                 f"puts the engine's {' and '.join(ground)} on the ground)")
        if frame in ("unity", "opengl") and "y" in columns:
            raise _err(where, "logs.columns.y", f"nothing: frame '{frame}' takes the ground "
                       "plane from x and z (y is up)")
    topics = _topic_maps(raw["topics"], where) if "topics" in raw else {}
    if topics and frame in ("unity", "opengl"):
        raise _err(where, "logs.frame", "'none' or 'unreal' for ROS bags (the y-up frames need "
                   "a z column, which bags do not map)")
    return LogsSpec(manifest, clock, delimiter, decimal, skip, comment, header, tuple(names),
                    frame, preset_name, columns, topics, _parse_gaze(raw.get("gaze"), where))
