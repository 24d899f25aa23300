"""ROS bag fixtures written with rosbags' own writers (ROS 1, ROS 2 sqlite3, ROS 2 MCAP).

Pose as ``nav_msgs/msg/Odometry`` on ``/ego/odom`` (header stamps ``t``, receive time ``t +
receive_delay``), the operator's wheel as ``sensor_msgs/msg/Joy`` ``axes[0]`` on ``/operator/joy``
(normalised, float32 on the wire), optionally a ``std_msgs/msg/Bool`` rollover flag.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

ODOM, JOY, FLAG = "/ego/odom", "/operator/joy", "/ego/rollover"


def _ns(t: float) -> int:
    return round(t * 1e9)


def write_bag(path: Path, kind: str, t: np.ndarray, x: np.ndarray, y: np.ndarray,
              wheel: np.ndarray, *, wheel_t: np.ndarray | None = None,
              quat: np.ndarray | None = None, receive_delay: float = 0.005,
              rollover: tuple[np.ndarray, np.ndarray] | None = None,
              topics: tuple[str, ...] = (ODOM, JOY), odom_topic: str = ODOM,
              joy_topic: str = JOY) -> Path:
    """Write one trial; ``kind`` is ``'ros1'`` (``path`` a ``.bag``), ``'sqlite3'`` or ``'mcap'``
    (``path`` a bag folder). Stamps are whole nanoseconds of ``t``."""
    from rosbags.typesys import Stores, get_typestore

    ros1 = kind == "ros1"
    ts = get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.ROS2_HUMBLE)
    T = ts.types
    Time = T["builtin_interfaces/msg/Time"]

    def header(ns: int):
        kw = {"seq": 0} if ros1 else {}
        return T["std_msgs/msg/Header"](stamp=Time(sec=ns // 1_000_000_000,
                                                   nanosec=ns % 1_000_000_000),
                                        frame_id="map", **kw)

    def odom(ns: int, xi: float, yi: float, q: tuple[float, ...]):
        V3, P = T["geometry_msgs/msg/Vector3"], T["geometry_msgs/msg/Point"]
        pose = T["geometry_msgs/msg/Pose"](
            position=P(x=xi, y=yi, z=0.0),
            orientation=T["geometry_msgs/msg/Quaternion"](x=q[0], y=q[1], z=q[2], w=q[3]))
        twist = T["geometry_msgs/msg/Twist"](linear=V3(x=3.0, y=4.0, z=0.0),
                                             angular=V3(x=0.0, y=0.0, z=0.0))
        return T["nav_msgs/msg/Odometry"](
            header=header(ns), child_frame_id="ego",
            pose=T["geometry_msgs/msg/PoseWithCovariance"](pose=pose, covariance=np.zeros(36)),
            twist=T["geometry_msgs/msg/TwistWithCovariance"](twist=twist,
                                                              covariance=np.zeros(36)))

    def joy(ns: int, v: float):
        return T["sensor_msgs/msg/Joy"](header=header(ns), axes=np.array([v], np.float32),
                                        buttons=np.array([], np.int32))

    ser = ts.serialize_ros1 if ros1 else ts.serialize_cdr
    if quat is None:
        quat = np.tile([0.0, 0.0, 0.0, 1.0], (len(t), 1))
    wheel_t = t if wheel_t is None else wheel_t
    msgs: list[tuple[int, str, object, str]] = []
    for i, ti in enumerate(t):
        ns = _ns(ti)
        msgs.append((ns + _ns(receive_delay), ODOM,
                     odom(ns, float(x[i]), float(y[i]), tuple(quat[i])), "nav_msgs/msg/Odometry"))
    for i, ti in enumerate(wheel_t):
        ns = _ns(ti)
        msgs.append((ns + _ns(receive_delay), JOY, joy(ns, float(wheel[i])),
                     "sensor_msgs/msg/Joy"))
    if rollover is not None:
        for ti, v in zip(*rollover, strict=True):
            msgs.append((_ns(ti), FLAG, T["std_msgs/msg/Bool"](data=bool(v)),
                         "std_msgs/msg/Bool"))
    names = {ODOM: odom_topic, JOY: joy_topic}
    topics = tuple(names.get(t, t) for t in topics)
    msgs = [(s, names.get(tp, tp), m, mt) for s, tp, m, mt in msgs]
    msgs.sort(key=lambda m: m[0])
    types = {topic: mt for _, topic, _, mt in msgs}
    if ros1:
        from rosbags.rosbag1 import Writer as W1

        writer = W1(path)
    else:
        from rosbags.rosbag2 import StoragePlugin, Writer

        plugin = StoragePlugin.MCAP if kind == "mcap" else StoragePlugin.SQLITE3
        writer = Writer(path, version=9, storage_plugin=plugin)
    with writer as w:
        conns = {topic: w.add_connection(topic, types[topic], typestore=ts)
                 for topic in topics if topic in types}
        if FLAG in types and FLAG not in conns:
            conns[FLAG] = w.add_connection(FLAG, types[FLAG], typestore=ts)
        for stamp, topic, msg, mt in msgs:
            if topic in conns:
                w.write(conns[topic], stamp, ser(msg, mt))
    return path
