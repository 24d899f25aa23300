"""Property-based fuzzing of the readers, sidecars, protocol parser and folder walk (issue 12).

What must hold for any input: no exception escapes except the documented user errors
(:class:`~trialstats.errors.InputError` for a data file, :class:`~trialstats.errors.UsageError`
for a protocol), every message is one line quoting at most a short excerpt, a trial marked
valid has finite metrics, and every file of a logs folder shows up in the metrics table.

Runs are reproducible and short by default (``derandomize=True``, a few dozen examples each);
``TRIALSTATS_FUZZ_EXAMPLES=2000`` runs more.
"""

from __future__ import annotations

import gzip
import io
import json
import os
import shutil
import string
from pathlib import Path

import numpy as np
import pandas as pd
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from logmaker import lap_log, sidecar

from trialstats.errors import InputError, UsageError
from trialstats.logs import match_sidecar, read_log_arrays, read_sidecar
from trialstats.protocol import bundled_protocol_path, load_protocol, parse_protocol
from trialstats.route import Route
from trialstats.table import metrics_table

STUDY = load_protocol(bundled_protocol_path())
ROUTE = Route.from_protocol(STUDY)
PROTOCOL_TEXT = bundled_protocol_path().read_text()
EXAMPLES = int(os.environ.get("TRIALSTATS_FUZZ_EXAMPLES", "30"))
FUZZ = settings(max_examples=EXAMPLES, derandomize=True, deadline=None, database=None,
                suppress_health_check=[HealthCheck.function_scoped_fixture,
                                       HealthCheck.too_slow])
#: a message names the file (a temporary path here) and quotes at most ~200 characters
MAX_MESSAGE = 600


def _check_message(exc: Exception) -> None:
    text = str(exc)
    assert "\n" not in text and "\r" not in text, text
    assert len(text) <= MAX_MESSAGE, (len(text), text[:300])


json_scalars = (st.none() | st.booleans() | st.integers() | st.integers(2 ** 62, 2 ** 70)
                | st.floats() | st.text(max_size=12)
                | st.sampled_from(["DC", " DC", "200", "P01", "", "1", "1.0", "2.5"]))
json_values = st.recursive(json_scalars, lambda c: st.lists(c, max_size=3)
                           | st.dictionaries(st.text(max_size=4), c, max_size=3), max_leaves=6)
DESIGN_KEYS = ["participant", "method", "delay_ms", "repetition"]


@st.composite
def sidecars(draw: st.DrawFn) -> dict:
    out = {}
    good = sidecar()
    for key in DESIGN_KEYS:
        kind = draw(st.sampled_from(["good", "other", "missing"]))
        if kind == "good":
            out[key] = good[key]
        elif kind == "other":
            out[key] = draw(json_values)
    out.update(draw(st.dictionaries(st.text(max_size=6), json_values, max_size=3)))
    return out


@FUZZ
@given(raw=sidecars())
def test_any_sidecar_object_is_matched_or_an_input_error(raw: dict) -> None:
    try:
        out = match_sidecar(raw, STUDY, "t.json")
    except InputError as exc:
        _check_message(exc)
        return
    assert out["method"] in ("DC", "PTGC", "ePTGC") and isinstance(out["repetition"], int)


@FUZZ
@given(data=st.binary(max_size=400) | sidecars().map(
    lambda d: json.dumps(d, allow_nan=True).encode()))
def test_any_sidecar_file_is_read_or_an_input_error(tmp_path: Path, data: bytes) -> None:
    p = tmp_path / "t.json"
    p.write_bytes(data)
    try:
        read_sidecar(p, STUDY)
    except InputError as exc:
        _check_message(exc)


numbers = st.floats(allow_nan=True, allow_infinity=True) | st.floats(-1e3, 1e3)
text_cells = st.text(alphabet=string.printable + "\0\u00e9", max_size=8)


@st.composite
def log_frames(draw: st.DrawFn) -> pd.DataFrame:
    n = draw(st.integers(0, 25))
    cols = {}
    for col in ["t", "x", "y", "steer", "rollover", "roll", "speed", "note"]:
        kind = draw(st.sampled_from(["good", "good", "numbers", "text", "missing"]))
        if kind == "missing" or (kind == "good" and col == "note"):
            continue
        if kind == "good":
            base = lap_log(ROUTE, speed_mps=10.0).iloc[:n]
            cols[col] = (base[col].to_numpy() if col in base else np.zeros(n)).astype(float)
        elif kind == "numbers":
            cols[col] = np.array(draw(st.lists(numbers, min_size=n, max_size=n)), dtype=float)
        else:
            cols[col] = draw(st.lists(text_cells, min_size=n, max_size=n))
    return pd.DataFrame(cols)


def _write_log(df: pd.DataFrame, path: Path) -> None:
    if path.name.endswith(".parquet"):
        df.to_parquet(path, index=False)
    elif path.name.endswith(".csv.gz"):
        df.to_csv(path, index=False, compression="gzip")
    else:
        df.to_csv(path, index=False)


@FUZZ
@given(df=log_frames(), fmt=st.sampled_from(["csv", "csv.gz", "parquet"]))
def test_any_log_table_is_read_or_an_input_error(tmp_path: Path, df: pd.DataFrame,
                                                 fmt: str) -> None:
    p = tmp_path / f"t.{fmt}"
    try:
        _write_log(df, p)
    except Exception:  # a frame pyarrow cannot store (mixed text/NUL): not a reader's input
        return
    try:
        arrays = read_log_arrays(p)
    except InputError as exc:
        _check_message(exc)
        return
    assert all(np.isfinite(arrays[c]).all() for c in ("t", "x", "y", "steer"))
    assert (np.diff(arrays["t"]) > 0).all()


@FUZZ
@given(data=st.binary(max_size=600), fmt=st.sampled_from(["csv", "csv.gz", "parquet"]),
       zipped=st.booleans())
def test_any_bytes_are_read_or_an_input_error(tmp_path: Path, data: bytes, fmt: str,
                                              zipped: bool) -> None:
    p = tmp_path / f"t.{fmt}"
    p.write_bytes(gzip.compress(data) if zipped else data)
    try:
        read_log_arrays(p)
    except InputError as exc:
        _check_message(exc)


toml_values = st.recursive(
    st.booleans() | st.integers() | st.integers(2 ** 62, 2 ** 64)
    | st.floats(allow_nan=True, allow_infinity=True).map(
        lambda v: {float("inf"): "inf", float("-inf"): "-inf"}.get(v, "nan" if v != v else
                                                                    repr(v)))
    | st.text(max_size=10).map(json.dumps) | st.just('"c.csv"'),
    lambda c: st.lists(c, max_size=3).map(lambda xs: "[" + ", ".join(map(str, xs)) + "]"),
    max_leaves=5).map(str)


@FUZZ
@given(line=st.integers(0, len(PROTOCOL_TEXT.splitlines()) - 1), value=toml_values,
       junk=st.text(max_size=30))
def test_any_protocol_is_parsed_or_a_usage_error(tmp_path: Path, line: int, value: str,
                                                 junk: str) -> None:
    """The bundled protocol with one value replaced (or a line of junk added): a Protocol
    whose route can be built, or a one-line UsageError."""
    lines = PROTOCOL_TEXT.splitlines()
    if "=" in lines[line] and not lines[line].lstrip().startswith("#"):
        key = lines[line].split("=", 1)[0]
        lines[line] = f"{key}= {value}"
    else:
        lines.insert(line, junk)
    (tmp_path / "c.csv").write_text("x,y\n0,0\n")
    try:
        proto = parse_protocol("\n".join(lines), "p.toml", tmp_path)
        Route.from_protocol(proto)
    except UsageError as exc:
        _check_message(exc)


NAMES = st.sampled_from(["a", "b", "sub/a", "sub/c", "sub/deep/d", ".hidden", "protocol"])
SUFFIXES = st.sampled_from([".csv", ".csv.gz", ".parquet", ".json", ".gaze.csv", ".txt", ""])


@st.composite
def folders(draw: st.DrawFn) -> dict[str, bytes]:
    files: dict[str, bytes] = {}
    good = lap_log(ROUTE, speed_mps=10.0)
    for _ in range(draw(st.integers(1, 6))):
        name = draw(NAMES) + draw(SUFFIXES)
        kind = draw(st.sampled_from(["good", "bytes", "sidecar"]))
        if kind == "bytes":
            files[name] = draw(st.binary(max_size=100))
        elif kind == "sidecar" or name.endswith(".json"):
            files[name] = json.dumps(draw(sidecars())).encode()
        elif name.endswith(".parquet"):
            buf = io.BytesIO()
            good.to_parquet(buf, index=False)
            files[name] = buf.getvalue()
        else:
            text = good.to_csv(index=False).encode()
            files[name] = gzip.compress(text) if name.endswith(".gz") else text
    return files


@settings(FUZZ, max_examples=max(5, EXAMPLES // 3))
@given(files=folders())
def test_every_file_of_a_folder_is_in_the_table(tmp_path_factory, files: dict) -> None:
    logs = tmp_path_factory.mktemp("logs")
    for name, data in files.items():
        (logs / name).parent.mkdir(parents=True, exist_ok=True)
        (logs / name).write_bytes(data)
    shutil.copy(bundled_protocol_path(), logs / "protocol.toml")
    table = metrics_table(logs, protocol=STUDY, jobs=1)
    expected = {n for n in files if not any(part.startswith(".") for part in n.split("/"))}
    expected.discard("protocol.toml")
    # a sidecar or gaze file belongs to the trial beside it; everything else has its own row
    rows = set(table["file"])
    for name in expected:
        stem = name.split(".", 1)[0] if "/" not in name else name.rsplit(".", 1)[0]
        owned = name.endswith(".json") or ".gaze." in name
        assert name in rows or (owned and any(r.startswith(stem.split(".")[0] + ".")
                                              for r in rows)), (name, rows)
    for msg in table["message"]:
        assert "\n" not in msg and len(msg) <= MAX_MESSAGE
    valid = table[table["valid"]]
    assert np.isfinite(valid[["D2C", "TCT", "SE", "avg_speed_kmh"]].to_numpy(float)).all()
