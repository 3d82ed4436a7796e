"""Test helper: a step-response flight of a plant, written as a CSV, a ROS 1/ROS 2 bag
(rosbags' writers) and a PX4 ULog (written here from the ULog file-format spec, so the
reader is checked against an independent writer; pyulog only reads it back).

Frames: the plant flies in ENU/FLU; the ULog gets NED/FRD (quaternions through SciPy's
Rotation, independent of tavn_gen.logs), the bags ENU with the twist in the body frame.
"""
from __future__ import annotations

import math
import struct
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

#: The invented PX4 thrust map of the synthetic ULog/CSV: throttle = C0 + C1·T_cmd.
C0, C1 = 0.05, 0.04
H = 0.01                      # control period (s)


def schedule(steps_deg=(8.0, -8.0, 12.0, -12.0), hold=2.0, release=1.5):
    """[(duration, roll_deg, pitch_deg, yaw_rate, dz)]: hover, roll steps, pitch steps,
    yaw-rate steps, altitude steps (climb/descend for the thrust map), hover."""
    s = [(2.0, 0, 0, 0, 0)]
    for a in steps_deg:
        s += [(hold, a, 0, 0, 0), (release, 0, 0, 0, 0)]
    for a in steps_deg:
        s += [(hold, 0, a, 0, 0), (release, 0, 0, 0, 0)]
    for r in (0.5, -0.5):
        s += [(3.0, 0, 0, r, 0), (2.0, 0, 0, 0, 0)]
    s += [(4.0, 0, 0, 0, 3.0), (4.0, 0, 0, 0, -3.0), (2.0, 0, 0, 0, 0)]
    return s


def fly_steps(cfg, plant, sensors=None, acc_std=0.05, seed=1, sched=None):
    """Fly the schedule with an altitude hold; returns a dict of per-tick arrays:
    t (n,), u (n, 4) commands applied over [t_k, t_k + H), x (n, 9) measured states at
    t_k, acc (n, 3) world acceleration at t_k (noisy) or None."""
    g = cfg.model.g
    rng = np.random.default_rng(seed)
    x0 = np.array([0.0, 0.0, 10.0, 0.0, 0.0, 0.3, 0.0, 0.0, 0.0])
    plant.reset(x0)
    meas = (lambda x: x) if sensors is None else sensors.measure
    t, U, X, ACC = [], [], [], []
    z_ref = x0[2]
    k = 0
    has_acc = hasattr(plant, "acceleration")
    for dur, r, p, yr, dz in (sched or schedule()):
        z_goal = z_ref + dz
        for _ in range(int(round(dur / H))):
            x = meas(plant.state())
            tilt = math.cos(x[3]) * math.cos(x[4])
            T = (g + 2.0 * (z_goal - x[2]) - 3.0 * x[8]) / max(tilt, 0.5)
            T = float(np.clip(T, 0.5 * g, 1.5 * g))
            u = [math.radians(r), math.radians(p), yr, T]
            t.append(k * H)
            U.append(u)
            X.append(x)
            if has_acc:
                ACC.append(plant.acceleration() + acc_std * rng.standard_normal(3))
            plant.step(u, H)
            k += 1
        z_ref = z_goal
    return {"t": np.array(t), "u": np.array(U), "x": np.array(X),
            "acc": np.array(ACC) if has_acc else None}


# ------------------------------------------------------------------ CSV
def write_csv(path, fl, thrust="throttle"):
    """The documented CSV; ``thrust``: "throttle" (C0 + C1·T) or "thrust_cmd" (m/s²)."""
    cols = ["t", "roll_cmd", "pitch_cmd", "yaw_rate_cmd", thrust, "roll", "pitch", "yaw",
            "vx", "vy", "vz"]
    u, x = fl["u"], fl["x"]
    th = C0 + C1 * u[:, 3] if thrust == "throttle" else u[:, 3]
    data = np.column_stack([fl["t"], u[:, 0], u[:, 1], u[:, 2], th, x[:, 3:6], x[:, 6:9]])
    with open(path, "w") as f:
        f.write("# synthetic step-response flight\n" + ",".join(cols) + "\n")
        for row in data:
            f.write(",".join(repr(float(v)) for v in row) + "\n")
    return Path(path)


# ------------------------------------------------------------------ ROS bags
def _ros_messages(store, fl, mass):
    T = store.types
    Time = T["builtin_interfaces/msg/Time"]
    Header = T["std_msgs/msg/Header"]
    V3, Pt, Q = T["geometry_msgs/msg/Vector3"], T["geometry_msgs/msg/Point"], T["geometry_msgs/msg/Quaternion"]
    rpyt = T["mav_msgs/msg/RollPitchYawrateThrust"]
    odom = T["nav_msgs/msg/Odometry"]
    kw = {"seq": 0} if "seq" in Header.__dataclass_fields__ else {}
    for k, (t, u, x) in enumerate(zip(fl["t"], fl["u"], fl["x"])):
        sec = int(t)
        stamp = Time(sec=sec, nanosec=int(round((t - sec) * 1e9)))
        hdr = Header(stamp=stamp, frame_id="world", **kw)
        R = Rotation.from_euler("ZYX", [x[5], x[4], x[3]])
        qx, qy, qz, qw = R.as_quat()
        vb = R.inv().apply(x[6:9])
        o = odom(header=hdr, child_frame_id="base_link",
                 pose=T["geometry_msgs/msg/PoseWithCovariance"](
                     pose=T["geometry_msgs/msg/Pose"](position=Pt(x=x[0], y=x[1], z=x[2]),
                                                      orientation=Q(x=qx, y=qy, z=qz, w=qw)),
                     covariance=np.zeros(36)),
                 twist=T["geometry_msgs/msg/TwistWithCovariance"](
                     twist=T["geometry_msgs/msg/Twist"](linear=V3(x=vb[0], y=vb[1], z=vb[2]),
                                                        angular=V3(x=0.0, y=0.0, z=0.0)),
                     covariance=np.zeros(36)))
        c = rpyt(header=hdr, roll=u[0], pitch=u[1], yaw_rate=u[2],
                 thrust=V3(x=0.0, y=0.0, z=mass * u[3]))
        ns = int(round(t * 1e9)) + 1
        yield ns, "/neo/odometry", "nav_msgs/msg/Odometry", o
        yield ns, "/neo/command/roll_pitch_yawrate_thrust", "mav_msgs/msg/RollPitchYawrateThrust", c


def write_bag(path, fl, mass, ros1=False, extra_odom_topic=None):
    """A ROS 2 bag folder (sqlite3, rosbag2 v9) or a ROS 1 ``.bag`` via rosbags."""
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore
    from tavn_gen.logs import MAV_MSGS_RPYT
    store = get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.ROS2_HUMBLE)
    store.register(get_types_from_msg(MAV_MSGS_RPYT, "mav_msgs/msg/RollPitchYawrateThrust"))
    if ros1:
        from rosbags.rosbag1 import Writer
        w = Writer(path)
        ser = store.serialize_ros1
    else:
        from rosbags.rosbag2 import Writer
        w = Writer(path, version=9)
        ser = store.serialize_cdr
    conns = {}
    with w:
        for ns, topic, typ, msg in _ros_messages(store, fl, mass):
            if topic not in conns:
                conns[topic] = w.add_connection(topic, typ, typestore=store)
                if extra_odom_topic and typ == "nav_msgs/msg/Odometry":
                    conns[extra_odom_topic] = w.add_connection(extra_odom_topic, typ, typestore=store)
            w.write(conns[topic], ns, ser(msg, typ))
    return Path(path)


# ------------------------------------------------------------------ ULog
_ULOG_TOPICS = {
    "vehicle_attitude": ("uint64_t timestamp;float[4] q;", "<Q4f"),
    "vehicle_attitude_setpoint": ("uint64_t timestamp;float[4] q_d;float[3] thrust_body;"
                                  "float yaw_sp_move_rate;", "<Q4f3ff"),
    "vehicle_local_position": ("uint64_t timestamp;float x;float y;float z;float vx;float vy;"
                               "float vz;float ax;float ay;float az;", "<Q9f"),
    "vehicle_thrust_setpoint": ("uint64_t timestamp;float[3] xyz;", "<Q3f"),
}
_ENU_NED = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
_FLU_FRD = np.diag([1.0, -1.0, -1.0])


def _msg(kind: str, payload: bytes) -> bytes:
    return struct.pack("<HB", len(payload), ord(kind)) + payload


def _ned_quat(roll, pitch, yaw):
    """(w, x, y, z) of R_NED_FRD = M·R_ENU_FLU·F."""
    R = _ENU_NED @ Rotation.from_euler("ZYX", [yaw, pitch, roll]).as_matrix() @ _FLU_FRD
    x, y, z, w = Rotation.from_matrix(R).as_quat()
    return w, x, y, z


def write_ulog(path, fl, topics=None):
    """ULog v1: header, flag bits, formats, subscriptions, data (µs timestamps)."""
    topics = list(topics or _ULOG_TOPICS)
    out = bytearray(b"ULog\x01\x12\x35" + bytes([1]) + struct.pack("<Q", 0))
    out += _msg("B", bytes(8) + bytes(8) + struct.pack("<3Q", 0, 0, 0))
    out += _msg("I", bytes([len("char[9] sys_name")]) + b"char[9] sys_name" + b"tavn-test")
    for name in topics:
        out += _msg("F", f"{name}:{_ULOG_TOPICS[name][0]}".encode())
    for i, name in enumerate(topics):
        out += _msg("A", struct.pack("<BH", 0, i) + name.encode())
    u, x, acc = fl["u"], fl["x"], fl["acc"]
    for k, t in enumerate(fl["t"]):
        ts = int(round(t * 1e6)) + 1000
        for i, name in enumerate(topics):
            fmt = _ULOG_TOPICS[name][1]
            if name == "vehicle_attitude":
                vals = (ts, *_ned_quat(*x[k, 3:6]))
            elif name == "vehicle_attitude_setpoint":
                thr = C0 + C1 * u[k, 3]
                vals = (ts, *_ned_quat(u[k, 0], u[k, 1], x[k, 5]), 0.0, 0.0, -thr, -u[k, 2])
            elif name == "vehicle_local_position":
                p, v, a = x[k, :3], x[k, 6:9], acc[k]
                vals = (ts, p[1], p[0], -p[2], v[1], v[0], -v[2], a[1], a[0], -a[2])
            else:
                vals = (ts, 0.0, 0.0, -(C0 + C1 * u[k, 3]))
            out += _msg("D", struct.pack("<H", i) + struct.pack(fmt, *vals))
    Path(path).write_bytes(bytes(out))
    return Path(path)
