"""Readers of foreign logs: ROS bags, mapped tables, manifests (trialstats.readers).

Fixtures are written here: bags with rosbags' own writers (tests/bagmaker.py), tables with
pandas. The reference for "the same metrics" is the same trial as a native Parquet log.
"""

from __future__ import annotations

import io
import json
import math
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from bagmaker import FLAG, JOY, ODOM, write_bag

from trialstats.errors import InputError, UsageError
from trialstats.protocol import load_protocol, parse_protocol
from trialstats.table import metrics_table

pytest.importorskip("rosbags")

BASE = """
name = "readers"
[design]
subject = "participant"
repetition = "repetition"
factors = [{ name = "method", levels = ["DC", "EPTGC"], reference = "DC" },
           { name = "delay_ms", levels = [200, 400] }]
[route]
width_m = 4.0
segments = [{ straight = 60.0 }]
"""
TOPICS = f"""
[logs.topics]
x = {{ topic = "{ODOM}", field = "pose.pose.position.x" }}
y = {{ topic = "{ODOM}", field = "pose.pose.position.y" }}
steer = {{ topic = "{JOY}", field = "axes[0]", scale = 450.0 }}
"""
ROLL = f'roll = {{ topic = "{ODOM}", field = "pose.pose.orientation", angle = "roll" }}\n'
META = {"participant": "P01", "method": "DC", "delay_ms": 200, "repetition": 1}
RATE = 50.0


def trial(n: int = 400, t0: float = 100.0) -> dict[str, np.ndarray]:
    """A 60 m straight driven at 10 m/s with a weave; the wheel as float32 (as on the wire)."""
    ns = np.round(t0 * 1e9).astype(np.int64) + np.arange(n, dtype=np.int64) * 20_000_000
    t = ns * 1e-9
    tau = t - t0
    wheel = np.float32(0.2 * np.sin(1.3 * tau) + 0.05).astype(np.float64)
    return {"t": t, "x": 10.0 * tau - 2.0, "y": 0.6 * np.sin(0.4 * tau), "wheel": wheel}


def folder(tmp: Path, name: str, logs_toml: str) -> Path:
    d = tmp / name
    d.mkdir()
    (d / "protocol.toml").write_text(BASE + logs_toml)
    return d


def sidecar(path: Path, **over) -> None:
    path.write_text(json.dumps({**META, **over}))


def table(d: Path) -> pd.DataFrame:
    return metrics_table(d, protocol=load_protocol(d / "protocol.toml"), jobs=1)


def rel_close(a: float, b: float, tol: float = 1e-9) -> bool:
    return math.isfinite(a) and math.isfinite(b) and abs(a - b) <= tol * max(abs(a), abs(b))


# -- the same trial from every source --------------------------------------------------------
def test_same_trial_same_metrics_from_every_source(tmp_path):
    tr = trial()
    native = folder(tmp_path, "native", "")
    pd.DataFrame({"t": tr["t"], "x": tr["x"], "y": tr["y"],
                  "steer": tr["wheel"] * 450.0}).to_parquet(native / "a.parquet")
    sidecar(native / "a.json")
    rows = {"native": table(native).iloc[0]}
    for kind in ("mcap", "sqlite3", "ros1"):
        d = folder(tmp_path, kind, TOPICS)
        name = "a.bag" if kind == "ros1" else "a"
        write_bag(d / name, kind, tr["t"], tr["x"], tr["y"], tr["wheel"])
        sidecar(d / "a.json")
        rows[kind] = table(d).iloc[0]
    # a bare .mcap file (no metadata.yaml) is a trial of its own too
    bare = folder(tmp_path, "bare", TOPICS)
    write_bag(tmp_path / "tmpbag", "mcap", tr["t"], tr["x"], tr["y"], tr["wheel"])
    (tmp_path / "tmpbag" / "tmpbag.mcap").rename(bare / "a.mcap")
    sidecar(bare / "a.json")
    rows["bare mcap"] = table(bare).iloc[0]
    # a mapped CSV as a CARLA client logs it: ms, left-handed y, normalised wheel
    mapped = folder(tmp_path, "mapped", """
[logs]
frame = "unreal"
[logs.columns]
t = { column = "timestamp_ms", scale = 0.001 }
x = { column = "PosX" }
y = { column = "PosY" }
steer = { column = "SteeringWheel", scale = 450.0 }
""")
    pd.DataFrame({"timestamp_ms": np.round(tr["t"] * 1000).astype(np.int64), "PosX": tr["x"],
                  "PosY": -tr["y"], "SteeringWheel": tr["wheel"]}).to_csv(
        mapped / "a.csv", index=False, float_format="%.17g")
    sidecar(mapped / "a.json")
    rows["mapped csv"] = table(mapped).iloc[0]
    ref = rows["native"]
    assert ref["exclusion"] == "" and np.isfinite(ref[["D2C", "TCT", "SE"]].astype(float)).all()
    for source, row in rows.items():
        assert row["exclusion"] != "error", (source, row["message"])
        for metric in ("D2C", "TCT", "SE"):
            assert rel_close(row[metric], ref[metric]), (source, metric, row[metric],
                                                         ref[metric])


def test_clock_header_or_receive(tmp_path):
    from trialstats.readers.bags import read_bag_columns

    tr = trial(50)
    bag = write_bag(tmp_path / "a", "mcap", tr["t"], tr["x"], tr["y"], tr["wheel"],
                    receive_delay=0.25)
    header = parse_protocol(BASE + TOPICS).logs
    receive = parse_protocol(BASE + TOPICS.replace("[logs.topics]",
                                                   "[logs]\nclock = \"receive\"\n"
                                                   "[logs.topics]")).logs
    unreal = parse_protocol(BASE + TOPICS.replace("[logs.topics]", "[logs]\nframe = \"unreal\"\n"
                                                  "[logs.topics]")).logs
    np.testing.assert_array_equal(read_bag_columns(bag, unreal)["y"].to_numpy(), -tr["y"])
    th = read_bag_columns(bag, header)["t"].to_numpy()
    tr_ = read_bag_columns(bag, receive)["t"].to_numpy()
    np.testing.assert_allclose(th, tr["t"], rtol=0, atol=1e-12)
    np.testing.assert_allclose(tr_ - th, 0.25, rtol=0, atol=1e-9)


def test_resampled_onto_pose_stamps(tmp_path):
    """The wheel at other times is interpolated linearly (exact for a linear signal), the trial
    cut to the span both cover; a flag holds its last value."""
    from trialstats.readers.bags import read_bag_columns

    t = 10.0 + np.arange(100) * 0.02
    wheel_t = 10.013 + np.arange(100) * 0.02  # 13 ms after each pose
    wheel = np.float32(0.001 * np.arange(100)).astype(float)  # linear in time
    flag_t, flag_v = np.array([10.5, 11.0]), np.array([0, 1])
    bag = write_bag(tmp_path / "a", "mcap", t, t * 2, 0 * t, wheel, wheel_t=wheel_t,
                    rollover=(flag_t, flag_v))
    spec = parse_protocol(BASE + TOPICS + f"""rollover = {{ topic = "{FLAG}", field = "data" }}
speed = {{ from = "path" }}
""").logs
    spec = type(spec)(**{**spec.__dict__, "clock": "receive"})
    cols = {k: v.to_numpy() for k, v in read_bag_columns(bag, spec).items()}
    # pose receive times t + 5 ms; wheel receive times wheel_t + 5 ms
    assert cols["t"][0] == pytest.approx(t[1] + 0.005) and cols["t"][-1] == pytest.approx(
        t[-1] + 0.005)
    expect = np.interp(cols["t"], wheel_t + 0.005, wheel)
    np.testing.assert_allclose(cols["steer"], expect * 450, rtol=0, atol=1e-9)
    # a linear signal: the interpolation is exact between the float32 steps
    np.testing.assert_allclose(np.diff(cols["steer"]), 0.001 * 450, atol=1e-4)
    r = cols["rollover"]
    tt = cols["t"]
    assert np.isnan(r[tt < 10.5]).all() and (r[(tt >= 10.5) & (tt < 11.0)] == 0).all()
    assert (r[tt >= 11.0] == 1).all()
    np.testing.assert_allclose(cols["speed"], 2.0, atol=1e-9)  # x = 2 t


def test_angles_from_quaternion_and_speed_from_twist(tmp_path):
    from trialstats.readers.bags import read_bag_columns

    n = 20
    t = 1.0 + np.arange(n) * 0.1
    yaw = np.linspace(-3.0, 3.0, n)  # rad, a rotation about z
    roll = np.linspace(-0.5, 0.5, n)  # then about x: q = q_z(yaw) * q_x(roll)
    cy, sy, cr, sr = np.cos(yaw / 2), np.sin(yaw / 2), np.cos(roll / 2), np.sin(roll / 2)
    quat = np.column_stack([cy * sr, sy * sr, sy * cr, cy * cr]) * 3.0  # not unit: normalised
    bag = write_bag(tmp_path / "a.bag", "ros1", t, t, t, np.zeros(n), quat=quat)
    spec = parse_protocol(BASE + TOPICS + ROLL + f"""
speed = {{ topic = "{ODOM}", field = "twist.twist.linear" }}
steer_applied = {{ topic = "{ODOM}", field = "pose.pose.orientation", angle = "yaw" }}
""").logs
    cols = {k: v.to_numpy() for k, v in read_bag_columns(bag, spec).items()}
    np.testing.assert_allclose(cols["roll"], np.degrees(roll), atol=1e-9)
    np.testing.assert_allclose(cols["steer_applied"], np.degrees(yaw), atol=1e-9)
    np.testing.assert_allclose(cols["speed"], 5.0, atol=1e-12)  # |(3, 4, 0)|


# -- bad input: one error row each, nothing else lost ----------------------------------------
def test_bad_bags_are_error_rows_and_the_rest_is_analyzed(tmp_path):
    tr = trial(400)
    d = folder(tmp_path, "bags", TOPICS + ROLL + """
""")
    ok = write_bag(d / "good", "mcap", tr["t"], tr["x"], tr["y"], tr["wheel"])
    sidecar(d / "good.json")
    # a corrupt bag: the header of a bag, then garbage
    (d / "corrupt.bag").write_bytes(b"#ROSBAG V2.0\n" + bytes(range(256)) * 8)
    sidecar(d / "corrupt.json", repetition=2)
    write_bag(d / "notopic", "mcap", tr["t"], tr["x"], tr["y"], tr["wheel"], topics=(ODOM,))
    sidecar(d / "notopic.json", repetition=3)
    zero = np.tile([0.0, 0.0, 0.0, 1.0], (400, 1))
    zero[7] = 0.0
    write_bag(d / "zeroquat", "sqlite3", tr["t"], tr["x"], tr["y"], tr["wheel"], quat=zero)
    sidecar(d / "zeroquat.json", repetition=4)
    out = table(d).set_index("file")
    assert sorted(out.index) == ["corrupt.bag", "good", "notopic", "zeroquat"]
    assert out.loc["good", "exclusion"] == "" and np.isfinite(out.loc["good", "D2C"])
    msg = out["message"]
    assert (out.drop("good")["exclusion"] == "error").all()
    assert msg["corrupt.bag"].startswith("corrupt.bag: not a readable ROS bag")
    assert msg["notopic"] == (f"notopic: no topic '{JOY}' (logs.topics.steer); the bag has: "
                              f"{ODOM}")
    assert msg["zeroquat"].startswith(f"zeroquat: topic '{ODOM}': field "
                                      "'pose.pose.orientation' (logs.topics.roll): message 7")
    assert "quaternion of zero length" in msg["zeroquat"]
    assert all("\n" not in m for m in msg)
    assert ok.is_dir()


def test_field_that_does_not_exist_names_the_fields_that_do(tmp_path):
    tr = trial(50)
    d = folder(tmp_path, "f", TOPICS.replace("pose.pose.position.y", "pose.pose.positon.y"))
    write_bag(d / "a", "mcap", tr["t"], tr["x"], tr["y"], tr["wheel"])
    sidecar(d / "a.json")
    msg = table(d).iloc[0]["message"]
    assert msg == (f"a: topic '{ODOM}': field 'pose.pose.positon.y' (logs.topics.y): no "
                   "'positon' in pose.pose (it has: position, orientation)")


def test_bag_folder_files_are_not_trials_and_bags_need_topics(tmp_path):
    tr = trial(50)
    d = folder(tmp_path, "native", "")
    write_bag(d / "run1", "sqlite3", tr["t"], tr["x"], tr["y"], tr["wheel"])
    out = table(d)
    assert list(out["file"]) == ["run1"]  # not run1/metadata.yaml, run1/run1.db3
    with pytest.raises(UsageError, match=r"run1: is itself a ROS 2 bag"):
        metrics_table(d / "run1", protocol=load_protocol(d / "protocol.toml"))
    assert out.iloc[0]["message"].startswith("run1: a ROS 2 bag folder, but the protocol reads "
                                             "no bags")


# -- manifest ----------------------------------------------------------------------------------
def test_manifest_identity_and_its_problems(tmp_path):
    tr = trial(400)
    d = folder(tmp_path, "m", TOPICS + '[logs]\nmanifest = "session/trials.csv"\n')
    (tmp_path / "m" / "session").mkdir()
    # paths in the protocol are relative to the protocol file
    (d / "session" / "trials.csv").write_text(
        "file,participant,method,delay_ms,repetition,note\n"
        "P01/run1,P01,DC,200,1,wet\n"
        "P01/run2.bag,P01,EPTGC,400,1,\n"
        "P01/twice,P01,DC,400,1,\n"
        "P01/twice/,P01,DC,400,2,\n"
        "P01/missing.bag,P01,DC,200,2,\n"
        ",P01,DC,200,3,\n"
        "P01/badlevel,P01,DC,300,1,\n")
    (d / "P01").mkdir()
    write_bag(d / "P01" / "run1", "mcap", tr["t"], tr["x"], tr["y"], tr["wheel"])
    write_bag(d / "P01" / "run2.bag", "ros1", tr["t"], tr["x"], tr["y"], tr["wheel"])
    write_bag(d / "P01" / "twice", "mcap", tr["t"], tr["x"], tr["y"], tr["wheel"])
    write_bag(d / "P01" / "badlevel", "mcap", tr["t"], tr["x"], tr["y"], tr["wheel"])
    write_bag(d / "P01" / "unlisted", "mcap", tr["t"], tr["x"], tr["y"], tr["wheel"])
    out = table(d).set_index("file")
    assert set(out.index) == {"P01/run1", "P01/run2.bag", "P01/twice", "P01/missing.bag",
                              "trials.csv line 7", "P01/badlevel", "P01/unlisted"}
    assert out.loc["P01/run1", "exclusion"] == "" and out.loc["P01/run1", "note"] == "wet"
    assert out.loc["P01/run2.bag", "method"] == "EPTGC"
    assert out.loc["P01/run2.bag", "delay_ms"] == 400
    msg = out["message"]
    assert msg["P01/twice"] == ("P01/twice: listed 2 times in the manifest trials.csv "
                                "(lines 4, 5); keep one")
    assert msg["P01/missing.bag"] == ("P01/missing.bag: listed in the manifest trials.csv "
                                      "(line 6) but there is no such file in the logs folder")
    assert msg["trials.csv line 7"] == ("trials.csv: line 7: column 'file' is empty (expected "
                                        "the trial's path relative to the logs folder)")
    assert msg["P01/badlevel"].startswith("trials.csv: line 8: key 'delay_ms': level '300'")
    assert msg["P01/unlisted"] == "P01/unlisted: not listed in the manifest trials.csv"
    assert (out.drop(["P01/run1", "P01/run2.bag"])["exclusion"] == "error").all()


def test_manifest_inside_the_logs_folder_is_not_a_trial(tmp_path):
    d = folder(tmp_path, "m", '[logs]\nmanifest = "trials.csv"\n')
    tr = trial(400)
    pd.DataFrame({"t": tr["t"], "x": tr["x"], "y": tr["y"],
                  "steer": tr["wheel"]}).to_csv(d / "a.csv", index=False)
    (d / "trials.csv").write_text("file,participant,method,delay_ms,repetition\n"
                                  "a.csv,P01,DC,200,1\n")
    out = table(d)
    assert list(out["file"]) == ["a.csv"] and out.iloc[0]["exclusion"] == ""


def test_manifest_protocol_errors(tmp_path):
    with pytest.raises(UsageError, match=r"key 'logs.manifest': expected an existing file"):
        parse_protocol(BASE + '[logs]\nmanifest = "nope.csv"\n', "p.toml", tmp_path)
    (tmp_path / "t.csv").write_text("file,participant\n")
    proto = parse_protocol(BASE + '[logs]\nmanifest = "t.csv"\n', "p.toml", tmp_path)
    with pytest.raises(UsageError, match=r"t.csv: manifest has no column 'method'"):
        metrics_table(tmp_path, protocol=proto)


# -- protocol keys ---------------------------------------------------------------------------
@pytest.mark.parametrize(("toml", "match"), [
    ('[logs]\nclok = "header"\n', r"unknown key 'logs.clok'"),
    ('[logs]\nclock = "wall"\n', r"key 'logs.clock': expected one of \['header', 'receive'\]"),
    ('[logs]\nframe = "unreal"\n[logs.columns]\nt = "a"\nx = "b"\nsteer = "c"\n',
     r"\[logs.columns\] needs 'y'"),
    ('[logs]\nframe = "unity"\n[logs.columns]\nt = "a"\nx = "b"\ny = "c"\nsteer = "d"\n',
     r"\[logs.columns\] needs 'z'"),
    ('[logs]\ndecimal = ","\n[logs.columns]\nt = "a"\nx = "b"\ny = "c"\nsteer = "d"\n',
     r"key 'logs.delimiter': expected a delimiter other than ','"),
    ('[logs.topics]\nx = { topic = "/a", field = "b" }\n', r"\[logs.topics\] needs 'y'"),
    (TOPICS + 'roll = { topic = "/a", field = "q", angle = "heading" }\n',
     r"key 'logs.topics.roll.angle': expected one of \['yaw', 'pitch', 'roll'\]"),
    ('[logs]\npreset = "carla"\n', r"key 'logs.preset': expected one of"),
    ('[logs]\nframe = "unity"\n' + TOPICS, r"key 'logs.frame': expected 'none' or 'unreal'"),
    ('[logs]\npreset = "opends"\n' + TOPICS, r"both 'topics' \(ROS bags\) and"),
])
def test_bad_logs_keys(toml, match):
    with pytest.raises(UsageError, match=match):
        parse_protocol(BASE + toml, "p.toml")


def test_bad_field_path_is_an_error_row(tmp_path):
    from trialstats.readers.bags import read_bag_columns

    tr = trial(20)
    bag = write_bag(tmp_path / "a", "mcap", tr["t"], tr["x"], tr["y"], tr["wheel"])
    spec = parse_protocol(BASE + TOPICS.replace("axes[0]", "axes[x]")).logs
    with pytest.raises(InputError, match=r"field 'axes\[x\]' is not a field path"):
        read_bag_columns(bag, spec)
    spec = parse_protocol(BASE + TOPICS.replace("axes[0]", "axes[3]")).logs
    with pytest.raises(InputError, match=r"no '3' in axes \(it has: a list of length 1\)"):
        read_bag_columns(bag, spec)


# -- the documented examples (docs/log-format.md), each with its sample --------------------
DOCS = Path(__file__).resolve().parents[1] / "docs" / "log-format.md"


def _blocks(kind: str) -> dict[str, str]:
    import re

    text = DOCS.read_text()
    pat = re.compile(rf"<!-- {kind}: (\S+) -->\n```[a-z]*\n(.*?)```", re.S)
    return {m.group(1): m.group(2) for m in pat.finditer(text)}


EXAMPLES, SAMPLES = _blocks("example"), _blocks("sample")


def _arrays(tmp_path: Path, name: str, suffix: str) -> dict[str, np.ndarray]:
    from trialstats.readers import read_trial_arrays

    path = tmp_path / f"a{suffix}"
    path.write_text(SAMPLES[name])
    proto = parse_protocol(BASE + EXAMPLES[name], "p.toml", tmp_path)
    return read_trial_arrays(path, protocol=proto)


def test_documented_examples_are_all_tested():
    assert set(EXAMPLES) == {"manifest", "ros_carla_bridge", "mapped_lab_csv", "opends",
                             "beamng", "carla_client", "tobii", "pupil_surface"}


@pytest.mark.parametrize(("name", "suffix", "expect"), [
    # values worked out by hand from the samples in the docs
    ("mapped_lab_csv", ".csv", {"t": [1.0, 1.05], "x": [0.0, 0.5], "y": [-0.5, -0.5],
                                "steer": [45.0, -45.0], "speed": [10.0, 10.0]}),
    ("opends", ".txt", {"t": [1714644900.0, 1714644900.05], "x": [10.5, 11.0],
                        "y": [20.25, 20.75], "steer": [45.0, -45.0], "speed": [10.0, 10.0],
                        "throttle": [0.5, 0.5], "brake": [0.0, 0.0]}),
    ("beamng", ".csv", {"t": [0.0, 0.05], "x": [-10.0, -10.0], "y": [5.0, 5.5],
                        "steer": [30.0, -30.0], "speed": [10.0, 10.0],
                        "roll": [0.5729577951308232, -0.5729577951308232],
                        "throttle": [0.4, 0.4]}),
    ("carla_client", ".csv", {"t": [12.5, 12.55], "x": [100.0, 100.4], "y": [2.0, 2.1],
                              "steer": [9.0, -9.0], "speed": [8.0, 8.0]}),
])
def test_documented_table_examples(tmp_path, name, suffix, expect):
    cols = _arrays(tmp_path, name, suffix)
    for col, values in expect.items():
        np.testing.assert_allclose(cols[col], values, rtol=1e-12, atol=1e-12, err_msg=col)


@pytest.mark.parametrize(("name", "expect"), [
    ("tobii", {"t": [1.0, 1.0111, 1.0222], "gaze_x": [0.5, 0.25, np.nan],
               "gaze_y": [0.5, 0.25, np.nan]}),
    ("pupil_surface", {"t": [1714644900.0, 1714644900.005], "gaze_x": [0.25, np.nan],
                       "gaze_y": [0.25, np.nan]}),
])
def test_documented_gaze_examples(tmp_path, name, expect):
    from trialstats.logs import read_gaze

    path = tmp_path / ("a.gaze.tsv" if name == "tobii" else "a.gaze.csv")
    path.write_text(SAMPLES[name])
    gaze = read_gaze(path, protocol=parse_protocol(BASE + EXAMPLES[name]))
    for col, values in expect.items():
        np.testing.assert_allclose(gaze[col], values, rtol=1e-12, err_msg=col)


def test_documented_manifest_example(tmp_path):
    d = folder(tmp_path, "m", EXAMPLES["manifest"])
    (d / "trials.csv").write_text(SAMPLES["trials.csv"])
    (d / "P01").mkdir()
    tr = trial(400)
    for stem in ("dc200_r1", "dc400_r1"):
        pd.DataFrame({"t": tr["t"], "x": tr["x"], "y": tr["y"], "steer": tr["wheel"]}).to_csv(
            d / "P01" / f"{stem}.csv", index=False)
    out = table(d)
    assert list(out["file"]) == ["P01/dc200_r1.csv", "P01/dc400_r1.csv"]
    assert list(out["delay_ms"]) == [200, 400] and list(out["session"]) == ["am", "am"]
    assert (out["exclusion"] == "").all()


def test_documented_ros_example(tmp_path):
    tr = trial(400)
    d = folder(tmp_path, "ros", EXAMPLES["ros_carla_bridge"])
    write_bag(d / "run1", "mcap", tr["t"], tr["x"], tr["y"], tr["wheel"],
              odom_topic="/carla/ego_vehicle/odometry", joy_topic="/joy")
    sidecar(d / "run1.json")
    native = folder(tmp_path, "native", "")
    pd.DataFrame({"t": tr["t"], "x": tr["x"], "y": tr["y"], "steer": tr["wheel"] * 450.0,
                  "speed": 5.0}).to_parquet(native / "run1.parquet")
    sidecar(native / "run1.json")
    got, ref = table(d).iloc[0], table(native).iloc[0]
    assert got["exclusion"] == ""
    for metric in ("D2C", "TCT", "SE"):
        assert rel_close(got[metric], ref[metric])


def test_gaze_export_errors(tmp_path):
    from trialstats.logs import read_gaze

    p = tmp_path / "a.gaze.tsv"
    p.write_text("Recording timestamp\tGaze X\n1\t2\n")
    proto = parse_protocol(BASE + EXAMPLES["tobii"])
    with pytest.raises(InputError, match=r"a.gaze.tsv: no column 'Gaze point X' "
                                         r"\(logs.gaze.format = 'tobii'\)"):
        read_gaze(p, protocol=proto)
    with pytest.raises(UsageError, match=r"format 'tobii' needs 'logs.gaze.screen_px'"):
        parse_protocol(BASE + '[logs.gaze]\nformat = "tobii"\n')
    with pytest.raises(UsageError, match=r"key 'logs.gaze.origin'"):
        parse_protocol(BASE + '[logs.gaze]\nformat = "pupil_surface"\n')


def test_tobii_bare_timestamp_is_microseconds_and_companions_are_not_trials(tmp_path):
    from trialstats.logs import read_gaze

    d = folder(tmp_path, "g", '[logs.gaze]\nformat = "tobii"\nscreen_px = [100, 100]\n')
    tr = trial(400)
    pd.DataFrame({"t": tr["t"], "x": tr["x"], "y": tr["y"], "steer": tr["wheel"]}).to_csv(
        d / "a.csv", index=False)
    sidecar(d / "a.json")
    (d / "a.gaze.tsv").write_text("Recording timestamp\tGaze point X\tGaze point Y\n"
                                  "2500000\t50\t25\n2511000\t10\t90\n")
    gaze = read_gaze(d / "a.gaze.tsv", protocol=load_protocol(d / "protocol.toml"))
    np.testing.assert_allclose(gaze["t"], [2.5, 2.511])
    np.testing.assert_allclose(gaze["gaze_x"], [0.5, 0.1])
    assert list(table(d)["file"]) == ["a.csv"]


def test_mapped_unity_frame_comment_and_missing_column(tmp_path):
    from trialstats.readers import read_trial_arrays

    proto = parse_protocol(BASE + """
[logs]
frame = "unity"
comment = "#"
[logs.columns]
t = "time"
x = "px"
z = "pz"
steer = { column = "wheel", offset = -1.0 }
rollover = "flipped"
""")
    p = tmp_path / "a.tsv"
    p.write_text("# unity export\ntime\tpx\tpy\tpz\twheel\tflipped\n"
                 "0\t1\t9\t2\t1\tfalse\n0.1\t3\t9\t4\t2\ttrue\n")
    cols = read_trial_arrays(p, protocol=proto)
    np.testing.assert_allclose(cols["x"], [1, 3])
    np.testing.assert_allclose(cols["y"], [2, 4])  # unity: the ground plane is x-z
    np.testing.assert_allclose(cols["steer"], [0, 1])
    np.testing.assert_allclose(cols["rollover"], [0, 1])
    p.write_text("time\tpx\tpz\n0\t1\t2\n")
    with pytest.raises(InputError, match=r"a.tsv: no column 'wheel' \(mapped to 'steer' by "
                                         r"logs.columns.steer\); the file has 'time', 'px', "
                                         r"'pz'"):
        read_trial_arrays(p, protocol=proto)


@pytest.mark.parametrize("kind", ["sqlite3", "mcap", "ros1"])
@pytest.mark.parametrize("clock", ["header", "receive"])
def test_fast_cdr_path_equals_rosbags_deserializer(tmp_path, monkeypatch, clock, kind):
    """trialstats.readers.cdr reads the same numbers as deserializing every message."""
    import trialstats.readers.bags as bags

    n = 60
    t = 5.0 + np.arange(n) * 0.02
    yaw = np.linspace(-2.0, 2.0, n)
    quat = np.column_stack([0 * yaw, 0 * yaw, np.sin(yaw / 2), np.cos(yaw / 2)])
    bag = write_bag(tmp_path / ("a.bag" if kind == "ros1" else "a"), kind, t, np.cos(t),
                    np.sin(t),
                    np.float32(np.linspace(-1, 1, n)).astype(float),
                    wheel_t=t + 0.007, quat=quat, rollover=(t[::7], np.arange(len(t[::7])) % 2))
    toml = BASE + TOPICS.replace("[logs.topics]", f'[logs]\nclock = "{clock}"\n[logs.topics]') \
        + ROLL.replace('"roll"', '"yaw"').replace("roll =", "steer_applied =") + (
        f'speed = {{ topic = "{ODOM}", field = "twist.twist.linear" }}\n'
        f'throttle = {{ topic = "{JOY}", field = "header.stamp.nanosec", scale = 1e-9 }}\n')
    if clock == "receive":  # a Bool has no header
        toml += f'rollover = {{ topic = "{FLAG}", field = "data" }}\n'
    else:
        with pytest.raises(InputError, match=f"topic '{FLAG}' has no header"):
            bags.read_bag_columns(bag, parse_protocol(
                toml + f'rollover = {{ topic = "{FLAG}", field = "data" }}\n').logs)
    spec = parse_protocol(toml).logs
    results = []
    real = bags._fast
    monkeypatch.setattr(bags, "_fast", lambda *a, **k: results.append(real(*a, **k))
                        or results[-1])
    fast = {k: v.to_numpy() for k, v in bags.read_bag_columns(bag, spec).items()}
    assert len(results) >= 2 and all(r is not None for r in results)  # the fast path ran
    monkeypatch.setattr(bags, "_fast", lambda *a, **k: None)
    slow = {k: v.to_numpy() for k, v in bags.read_bag_columns(bag, spec).items()}
    assert fast.keys() == slow.keys() and len(fast["t"]) > 50
    for key in fast:
        np.testing.assert_array_equal(fast[key], slow[key], err_msg=key)


def test_mapped_row_names_parquet_gzip_and_pupil_scene(tmp_path):
    from trialstats.logs import read_gaze
    from trialstats.readers import read_trial_arrays

    proto = parse_protocol(BASE + EXAMPLES["opends"])
    p = tmp_path / "a.txt"
    lines = SAMPLES["opends"].splitlines()
    # the second data row goes back in time: it is line 6 of the file
    p.write_text("\n".join([*lines[:4], lines[5], lines[4]]) + "\n")
    with pytest.raises(InputError, match=r"a.txt: line 6: t goes back"):
        read_trial_arrays(p, protocol=proto)
    # the same mapping reads a Parquet file and a gzipped CSV
    table_proto = parse_protocol(BASE + EXAMPLES["carla_client"])
    df = pd.read_csv(io.StringIO(SAMPLES["carla_client"]))
    df.to_parquet(tmp_path / "b.parquet")
    df.to_csv(tmp_path / "c.csv.gz", index=False, compression="gzip")
    for name in ("b.parquet", "c.csv.gz"):
        cols = read_trial_arrays(tmp_path / name, protocol=table_proto)
        np.testing.assert_allclose(cols["y"], [2.0, 2.1])
        np.testing.assert_allclose(cols["steer"], [9.0, -9.0])
    # Pupil Cloud / Neon gaze.csv in scene-camera pixels
    g = tmp_path / "a.gaze.csv"
    g.write_text("section id,recording id,timestamp [ns],gaze x [px],gaze y [px],worn\n"
                 "s,r,2000000000,800,300,1\ns,r,2004000000,400,900,0\n")
    proto = parse_protocol(BASE + '[logs.gaze]\nformat = "pupil_scene"\n'
                                  'screen_px = [1600, 1200]\n')
    gaze = read_gaze(g, protocol=proto)
    np.testing.assert_allclose(gaze["t"], [2.0, 2.004])
    np.testing.assert_allclose(gaze["gaze_x"], [0.5, np.nan])
    np.testing.assert_allclose(gaze["gaze_y"], [0.25, np.nan])


def test_cli_metrics_on_bags_and_the_missing_extra(tmp_path, monkeypatch, capsys):
    import sys

    from trialstats.cli import main

    tr = trial(400)
    d = folder(tmp_path, "cli", TOPICS)
    write_bag(d / "run1", "mcap", tr["t"], tr["x"], tr["y"], tr["wheel"])
    sidecar(d / "run1.json")
    out = tmp_path / "m.csv"
    assert main(["metrics", str(d), "-o", str(out)]) == 0
    got = pd.read_csv(out)
    assert list(got["file"]) == ["run1"] and bool(got["valid"].iloc[0])
    # without rosbags: one usage error saying how to install it, exit 2
    monkeypatch.setitem(sys.modules, "rosbags.highlevel", None)
    capsys.readouterr()
    assert main(["metrics", str(d), "-o", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.endswith("reading ROS bags needs the optional dependency 'rosbags': "
                        "pip install 'trialstats[ros]' (or pip install rosbags)")
    assert "\n" not in err


@pytest.mark.parametrize("module", ["spec", "mapped", "bags", "cdr", "manifest",
                                    "gaze_exports"])
def test_doctests(module):
    import doctest
    import importlib

    mod = importlib.import_module(f"trialstats.readers.{module}")
    result = doctest.testmod(mod, optionflags=doctest.NORMALIZE_WHITESPACE)
    assert result.failed == 0


@pytest.mark.slow
def test_analyze_mapped_logs_gives_the_statistics_of_native_logs(tmp_path):
    """`analyze` end to end: the same trials as mapped CSVs (other names, ms, CARLA's y) give
    the same ANOVA and pairwise tables, and the sample-trial figures read them too."""
    from test_pipeline import MINI_PROTOCOL, make_logs

    from trialstats.pipeline import analyze

    native = make_logs(tmp_path / "native")
    mapped = tmp_path / "mapped"
    mapped.mkdir()
    (mapped / "protocol.toml").write_text(MINI_PROTOCOL + """
[logs]
frame = "unreal"
[logs.columns]
t = { column = "timestamp_ms", scale = 0.001 }
x = { column = "PosX" }
y = { column = "PosY" }
steer = { column = "Wheel", scale = 2.0 }
""")
    for p in sorted(native.iterdir()):
        if p.suffix == ".json":
            (mapped / p.name).write_bytes(p.read_bytes())
        elif p.suffix == ".csv":
            try:
                df = pd.read_csv(p)
                out = pd.DataFrame({"timestamp_ms": np.round(df["t"] * 1000).astype(int),
                                    "PosX": df["x"], "PosY": -df["y"],
                                    "Wheel": df["steer"] / 2.0})
                out.to_csv(mapped / p.name, index=False, float_format="%.17g")
            except KeyError:  # the broken log stays broken
                (mapped / p.name).write_bytes(p.read_bytes())
    a = analyze(native, out=tmp_path / "out_native")
    b = analyze(mapped, out=tmp_path / "out_mapped")
    assert a.report_data and b.report_data
    for name in ("anova.csv", "pairwise.csv"):
        ta = pd.read_csv(tmp_path / "out_native" / name)
        tb = pd.read_csv(tmp_path / "out_mapped" / name)
        pd.testing.assert_frame_equal(ta, tb, rtol=1e-9)
    figs = {p.stem for p in (tmp_path / "out_mapped" / "figures").iterdir()}
    assert {"route", "steering"} <= figs
