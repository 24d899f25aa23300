"""Benchmark: ROS 2 MCAP bags into metrics against iterating the bags' raw messages.

Writes N one-minute ROS 2 bag folders (MCAP storage; default 200) with rosbags' writer:
``nav_msgs/msg/Odometry`` at 50 Hz (a lap of the study's route, 10.4 m/s, lateral wander) and
the operator's wheel as ``sensor_msgs/msg/Joy`` at 50 Hz, each with a JSON sidecar. Then times,
in the same run and on the same warm page cache:

* baseline: opening every bag with ``rosbags.highlevel.AnyReader`` and iterating its raw
  messages (``reader.messages()``, no deserialization), serially in this process;
* ``metrics_table`` on the folder with ``jobs=1`` (reading, deserializing, resampling,
  projection, metrics, the table), serially in this process;
* the same with the default jobs (every core).

Goal (issue 14): metrics (jobs=1) / baseline <= 2. Usage::

    python benchmarks/bench_bags.py [--n 200] [--keep DIR]
"""

from __future__ import annotations

import argparse
import json
import platform
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from trialstats.protocol import bundled_protocol_path, load_protocol
from trialstats.route import Route
from trialstats.table import metrics_table

ODOM, JOY = "/ego/odom", "/operator/joy"
TOPICS = f"""
[logs.topics]
x = {{ topic = "{ODOM}", field = "pose.pose.position.x" }}
y = {{ topic = "{ODOM}", field = "pose.pose.position.y" }}
steer = {{ topic = "{JOY}", field = "axes[0]", scale = 450.0 }}
"""


def generate(folder: Path, n: int, seed: int = 1) -> None:
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS2_HUMBLE)
    T = ts.types
    (folder / "protocol.toml").write_text(bundled_protocol_path().read_text() + TOPICS)
    route = Route.from_protocol(load_protocol(folder / "protocol.toml"))
    rng = np.random.default_rng(seed)
    ns = np.arange(3000, dtype=np.int64) * 20_000_000 + 1_700_000_000 * 1_000_000_000
    t = (ns - ns[0]) * 1e-9
    zeros36 = np.zeros(36)
    for i in range(n):
        s = t * route.length / 59.0
        e = sum(rng.uniform(0.2, 0.6) * np.sin(s / rng.uniform(5, 40) + rng.uniform(0, 6))
                for _ in range(4))
        p, h = route.point_at(s), route.heading_at(s)
        x, y = p[:, 0] - np.sin(h) * e, p[:, 1] + np.cos(h) * e
        wheel = np.clip(0.1 * np.sin(t / 3.0) + rng.normal(0, 0.01, t.size), -1, 1)
        bag = folder / f"p{i // 48 + 1:02d}_{i:04d}"
        with Writer(bag, version=9, storage_plugin=StoragePlugin.MCAP) as w:
            c_odom = w.add_connection(ODOM, "nav_msgs/msg/Odometry", typestore=ts)
            c_joy = w.add_connection(JOY, "sensor_msgs/msg/Joy", typestore=ts)
            for k in range(t.size):
                stamp = T["builtin_interfaces/msg/Time"](sec=int(ns[k] // 1_000_000_000),
                                                        nanosec=int(ns[k] % 1_000_000_000))
                header = T["std_msgs/msg/Header"](stamp=stamp, frame_id="map")
                pose = T["geometry_msgs/msg/Pose"](
                    position=T["geometry_msgs/msg/Point"](x=x[k], y=y[k], z=0.0),
                    orientation=T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0))
                v3 = T["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0)
                odom = T["nav_msgs/msg/Odometry"](
                    header=header, child_frame_id="ego",
                    pose=T["geometry_msgs/msg/PoseWithCovariance"](pose=pose,
                                                                   covariance=zeros36),
                    twist=T["geometry_msgs/msg/TwistWithCovariance"](
                        twist=T["geometry_msgs/msg/Twist"](linear=v3, angular=v3),
                        covariance=zeros36))
                joy = T["sensor_msgs/msg/Joy"](header=header,
                                               axes=np.array([wheel[k]], np.float32),
                                               buttons=np.zeros(0, np.int32))
                w.write(c_odom, int(ns[k]) + 3_000_000,
                        ts.serialize_cdr(odom, "nav_msgs/msg/Odometry"))
                w.write(c_joy, int(ns[k]) + 1_000_000,
                        ts.serialize_cdr(joy, "sensor_msgs/msg/Joy"))
        cond, rep = (i % 48) // 3, i % 3 + 1
        methods, delays = ["DC", "PTGC", "ePTGC"], [200, 400, 600, 800, 1000]
        method, delay = (("DC", 0) if cond == 15 else (methods[cond // 5], delays[cond % 5]))
        (folder / f"{bag.name}.json").write_text(json.dumps(
            {"participant": f"P{i // 48 + 1:02d}", "method": method, "delay_ms": delay,
             "repetition": rep}))


def iterate_raw(folder: Path) -> int:
    from rosbags.highlevel import AnyReader

    count = 0
    for bag in sorted(p.parent for p in folder.glob("*/metadata.yaml")):
        with AnyReader([bag]) as reader:
            for _ in reader.messages():
                count += 1
    return count


def best(fn, repeat: int) -> tuple[float, object]:
    times, out = [], None
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    return min(times), out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=200, help="bags (default 200)")
    ap.add_argument("--repeat", type=int, default=2, help="best of N timings (default 2)")
    ap.add_argument("--keep", type=Path, help="write the bags here and keep them")
    args = ap.parse_args(argv)
    folder = args.keep or Path(tempfile.mkdtemp(prefix="bench_bags_"))
    folder.mkdir(parents=True, exist_ok=True)
    try:
        if not (folder / "protocol.toml").exists():
            t0 = time.perf_counter()
            generate(folder, args.n)
            print(f"wrote {args.n} bags in {time.perf_counter() - t0:.1f} s", file=sys.stderr)
        proto = load_protocol(folder / "protocol.toml")
        iterate_raw(folder)  # warm the page cache
        base, count = best(lambda: iterate_raw(folder), args.repeat)
        serial, table = best(lambda: metrics_table(folder, protocol=proto, jobs=1), args.repeat)
        parallel, _ = best(lambda: metrics_table(folder, protocol=proto), args.repeat)
        errors = int((table["exclusion"] == "error").sum())
        from importlib.metadata import version

        print(f"Python {platform.python_version()}, rosbags {version('rosbags')}, numpy "
              f"{np.__version__}; {args.n} bags, {count} messages, {errors} error rows; "
              f"best of {args.repeat}")
        print("| step | seconds | messages/s | x baseline |")
        print("|---|---:|---:|---:|")
        for name, sec in (("baseline: AnyReader raw messages", base),
                          ("metrics_table, jobs=1", serial),
                          ("metrics_table, default jobs", parallel)):
            print(f"| {name} | {sec:.2f} | {count / sec:,.0f} | {sec / base:.2f} |")
    finally:
        if args.keep is None:
            shutil.rmtree(folder, ignore_errors=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
