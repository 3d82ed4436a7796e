"""Flight-log readers for identification: PX4 ULog, ROS 1/ROS 2 bags and a documented CSV.

Every reader returns a :class:`VehicleLog` in the project's conventions (world ENU,
body FLU, ZYX Euler angles, SI units; docs/design.md §1): time series of the
commands ``[φ_cmd, θ_cmd, ψ̇_cmd, thrust]`` and of the measured attitude, velocity
and (when logged) acceleration.  The thrust column is in the log's own unit,
named by :attr:`VehicleLog.thrust_unit`:

* ``"throttle"``: PX4's normalised thrust 0..1 (ULog, or a CSV ``throttle`` column);
* ``"newton"``: mav_msgs/RollPitchYawrateThrust ``thrust.z`` (ROS bags);
* ``"m/s2"``: mass-normalised thrust, the model's T (a CSV ``thrust_cmd`` column).

Formats:

* **ULog** (pyulog): ``vehicle_attitude`` (q, FRD→NED), ``vehicle_attitude_setpoint``
  (``q_d`` or ``roll_body``/``pitch_body``/``yaw_body``; ``yaw_sp_move_rate`` when
  present, else the derivative of the yaw setpoint), ``vehicle_local_position``
  (vx, vy, vz and ax, ay, az in NED), thrust from ``vehicle_thrust_setpoint.xyz[2]``,
  else ``vehicle_attitude_setpoint.thrust_body[2]``, else the older scalar ``thrust``.
* **ROS 1 / ROS 2 bags** (rosbags, no ROS install): mav_msgs/RollPitchYawrateThrust
  (roll, pitch, yaw_rate, thrust.z in N) and nav_msgs/Odometry (pose in the world
  frame, twist in the body frame, as RotorS and mav_control_rw publish it).  Topics
  are found by message type unless named.
* **CSV** (:data:`CSV_DOC`).
"""
from __future__ import annotations

import csv
import io
import math
import struct
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

__all__ = ["LogError", "VehicleLog", "read_log", "read_ulog", "read_bag", "read_csv",
           "CSV_DOC", "CSV_REQUIRED", "MAV_MSGS_RPYT", "ned_frd_to_enu_flu_euler"]


class LogError(ValueError):
    """A log cannot be used: missing file/topic/field, empty, truncated or unreadable."""


CSV_REQUIRED = ("t", "roll_cmd", "pitch_cmd", "roll", "pitch", "yaw", "vx", "vy", "vz")
CSV_OPTIONAL = ("yaw_rate_cmd", "thrust_cmd", "throttle", "ax", "ay", "az", "px", "py", "pz")
CSV_DOC = """\
CSV identification log: one header row naming the columns (any order; lines starting
with # are comments), then one row per sample, commands and measurements of the same
instant on one row.  Units SI; world ENU, body FLU, ZYX Euler angles (rad).
  required: t (s), roll_cmd, pitch_cmd (rad), roll, pitch, yaw (rad), vx, vy, vz (m/s, world)
  thrust:   thrust_cmd (mass-normalised, m/s^2) and/or throttle (normalised 0..1)
  optional: yaw_rate_cmd (Euler yaw rate, rad/s), ax, ay, az (m/s^2, world), px, py, pz (m)"""

#: mav_msgs/RollPitchYawrateThrust (ethz-asl/mav_comm), registered from its text.
MAV_MSGS_RPYT = """\
std_msgs/Header header
float64 roll
float64 pitch
float64 yaw_rate
geometry_msgs/Vector3 thrust
"""
RPYT_TYPE = "mav_msgs/msg/RollPitchYawrateThrust"
ODOM_TYPE = "nav_msgs/msg/Odometry"


@dataclass
class VehicleLog:
    """Commands and measurements of one flight, in the project's conventions.

    ``cmd`` (n, 4): φ_cmd, θ_cmd, ψ̇_cmd (NaN when not logged) and the thrust in
    :attr:`thrust_unit`, at times ``t_cmd``; ``att`` (m, 3), ``vel`` (m, 3) world and
    ``acc`` (m, 3) world or None, at times ``t_state``.  Times in s.
    """
    source: str
    fmt: str
    t_cmd: np.ndarray
    cmd: np.ndarray
    t_state: np.ndarray
    att: np.ndarray
    vel: np.ndarray
    acc: np.ndarray | None
    thrust_unit: str
    notes: list = field(default_factory=list)

    @property
    def has_yaw_rate_cmd(self) -> bool:
        return bool(np.any(np.isfinite(self.cmd[:, 2])))

    def check(self) -> "VehicleLog":
        """Sorted, finite, long enough; LogError naming what is wrong otherwise."""
        for name, t, arrays in (("commands", self.t_cmd, (self.cmd[:, [0, 1, 3]],)),
                                ("states", self.t_state, (self.att, self.vel))):
            if len(t) < 10:
                raise LogError(f"{self.source}: {len(t)} {name} samples, need at least 10 "
                               "(empty or truncated log)")
            if np.any(np.diff(t) < 0):
                order = np.argsort(t, kind="stable")
                t[:] = t[order]
                for a in arrays:
                    a[:] = a[order]
            for a in arrays:
                if not np.all(np.isfinite(a)):
                    bad = int(np.sum(~np.isfinite(a).all(axis=1)))
                    raise LogError(f"{self.source}: {bad} {name} samples are not finite")
        if self.acc is not None and not np.all(np.isfinite(self.acc)):
            self.acc = None
            self.notes.append("acceleration has non-finite samples: differentiated the velocity")
        lo, hi = max(self.t_cmd[0], self.t_state[0]), min(self.t_cmd[-1], self.t_state[-1])
        if hi - lo < 1.0:
            raise LogError(f"{self.source}: commands and states overlap for {max(hi - lo, 0):.2f} s"
                           " only, need at least 1 s")
        return self


# ------------------------------------------------------------------ frames
_M = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])   # NED <-> ENU
_F = np.diag([1.0, -1.0, -1.0])                                        # FRD <-> FLU


def _quat_rows_to_R(q):
    q = np.asarray(q, float)
    q = q / np.linalg.norm(q, axis=1, keepdims=True)
    w, x, y, z = q.T
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
        np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
        np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1)], 1)


def _R_to_euler_rows(R):
    roll = np.arctan2(R[:, 2, 1], R[:, 2, 2])
    pitch = -np.arcsin(np.clip(R[:, 2, 0], -1.0, 1.0))
    yaw = np.arctan2(R[:, 1, 0], R[:, 0, 0])
    return np.column_stack([roll, pitch, yaw])


def ned_frd_to_enu_flu_euler(q_ned_frd) -> np.ndarray:
    """ZYX Euler (φ, θ, ψ) in ENU/FLU of quaternions (w, x, y, z) rows, FRD body to NED
    world (PX4): R_ENU_FLU = M·R_NED_FRD·F (M swaps x, y and negates z; F = diag(1, −1, −1));
    equivalently φ = φ_FRD, θ = −θ_FRD, ψ = π/2 − ψ_NED."""
    return _R_to_euler_rows(_M @ _quat_rows_to_R(q_ned_frd) @ _F)


def _euler_rows_to_R(e):
    r, p, y = np.asarray(e, float).T
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    return np.stack([
        np.stack([cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr], -1),
        np.stack([sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr], -1),
        np.stack([-sp, cp * sr, cp * cr], -1)], 1)


# ------------------------------------------------------------------ dispatch
def read_log(path, *, cmd_topic: str | None = None, odom_topic: str | None = None,
             fmt: str | None = None) -> VehicleLog:
    """Read a ULog (``.ulg``), a ROS bag (``.bag`` file, rosbag2 folder, ``.db3``/``.mcap``)
    or a CSV (``.csv``); ``fmt`` (``ulog``, ``bag``, ``csv``) overrides the suffix."""
    p = Path(path)
    if not p.exists():
        raise LogError(f"log {str(p)!r}: no such file or folder")
    if fmt is None:
        suf = p.suffix.lower()
        fmt = ("bag" if p.is_dir() or suf in (".bag", ".db3", ".mcap") else
               "ulog" if suf in (".ulg", ".ulog") else "csv" if suf == ".csv" else None)
    if fmt == "ulog":
        log = read_ulog(p)
    elif fmt == "bag":
        log = read_bag(p, cmd_topic=cmd_topic, odom_topic=odom_topic)
    elif fmt == "csv":
        log = read_csv(p)
    else:
        raise LogError(f"log {str(p)!r}: unknown format (suffix {p.suffix!r}); allowed .ulg, "
                       ".bag, a rosbag2 folder (.db3/.mcap), .csv, or --format ulog|bag|csv")
    return log.check()


# ------------------------------------------------------------------ ULog
def _ulog_topic(ulog, name, source):
    for d in ulog.data_list:
        if d.name == name and d.multi_id == 0:
            return d.data
    present = sorted({d.name for d in ulog.data_list})
    raise LogError(f"{source}: no topic {name!r} in the ULog (present: "
                   f"{', '.join(present) if present else 'none'})")


def _fields(data, base, n):
    keys = [f"{base}[{i}]" for i in range(n)]
    if all(k in data for k in keys):
        return np.column_stack([np.asarray(data[k], float) for k in keys])
    return None


def read_ulog(path) -> VehicleLog:
    """PX4 ULog through pyulog (see the module docstring for topics and fields)."""
    from pyulog import ULog
    from pyulog.core import ULogException
    src = str(path)
    if Path(path).stat().st_size == 0:
        raise LogError(f"{src}: empty file")
    want = ["vehicle_attitude", "vehicle_attitude_setpoint", "vehicle_local_position",
            "vehicle_thrust_setpoint"]
    try:
        ulog = ULog(src, want, disable_str_exceptions=True)
    except (ULogException, struct.error, ValueError, IndexError, KeyError) as e:
        raise LogError(f"{src}: not a readable ULog ({str(e).splitlines()[0] if str(e) else type(e).__name__})") from None
    notes = []
    if not ulog.data_list:
        raise LogError(f"{src}: the ULog has no logged data (empty or truncated before the "
                       "data section)")
    if getattr(ulog, "file_corruption", False):
        notes.append("the ULog is truncated or corrupt at its end; used the data before it")
    att = _ulog_topic(ulog, "vehicle_attitude", src)
    sp = _ulog_topic(ulog, "vehicle_attitude_setpoint", src)
    lp = _ulog_topic(ulog, "vehicle_local_position", src)
    t_state = np.asarray(att["timestamp"], float) * 1e-6
    q = _fields(att, "q", 4)
    if q is None:
        raise LogError(f"{src}: vehicle_attitude has no q[0..3]")
    euler = ned_frd_to_enu_flu_euler(q)
    # velocity/acceleration from vehicle_local_position (NED) onto the attitude times
    t_lp = np.asarray(lp["timestamp"], float) * 1e-6
    for k in ("vx", "vy", "vz"):
        if k not in lp:
            raise LogError(f"{src}: vehicle_local_position has no field {k!r}")
    if len(t_lp) < 2:
        raise LogError(f"{src}: vehicle_local_position has {len(t_lp)} samples (truncated log)")
    ned_v = np.column_stack([lp["vx"], lp["vy"], lp["vz"]]).astype(float)
    vel = np.column_stack([np.interp(t_state, t_lp, ned_v[:, j]) for j in (1, 0, 2)])
    vel[:, 2] *= -1.0
    acc = None
    if all(k in lp for k in ("ax", "ay", "az")):
        ned_a = np.column_stack([lp["ax"], lp["ay"], lp["az"]]).astype(float)
        acc = np.column_stack([np.interp(t_state, t_lp, ned_a[:, j]) for j in (1, 0, 2)])
        acc[:, 2] *= -1.0
    keep = (t_state >= t_lp[0]) & (t_state <= t_lp[-1])
    t_state, euler, vel = t_state[keep], euler[keep], vel[keep]
    acc = acc[keep] if acc is not None else None
    # commands
    t_cmd = np.asarray(sp["timestamp"], float) * 1e-6
    qd = _fields(sp, "q_d", 4)
    if qd is not None:
        cmd_e = ned_frd_to_enu_flu_euler(qd)
    elif all(k in sp for k in ("roll_body", "pitch_body", "yaw_body")):
        cmd_e = np.column_stack([np.asarray(sp["roll_body"], float),
                                 -np.asarray(sp["pitch_body"], float),
                                 math.pi / 2 - np.asarray(sp["yaw_body"], float)])
    else:
        raise LogError(f"{src}: vehicle_attitude_setpoint has neither q_d[0..3] nor "
                       "roll_body/pitch_body/yaw_body")
    if "yaw_sp_move_rate" in sp:
        yaw_rate = -np.asarray(sp["yaw_sp_move_rate"], float)
    else:
        yaw_rate = _derivative(t_cmd, np.unwrap(cmd_e[:, 2]))
        notes.append("ψ̇_cmd: derivative of the yaw setpoint (no yaw_sp_move_rate field)")
    thrust = None
    for d in ulog.data_list:
        if d.name == "vehicle_thrust_setpoint" and d.multi_id == 0 and "xyz[2]" in d.data:
            tt = np.asarray(d.data["timestamp"], float) * 1e-6
            if len(tt) >= 2:
                thrust = _hold(t_cmd, tt, -np.asarray(d.data["xyz[2]"], float))
                notes.append("throttle: vehicle_thrust_setpoint.xyz[2]")
    if thrust is None:
        tb = _fields(sp, "thrust_body", 3)
        if tb is not None:
            thrust = -tb[:, 2]
            notes.append("throttle: vehicle_attitude_setpoint.thrust_body[2]")
        elif "thrust" in sp:
            thrust = np.asarray(sp["thrust"], float)
            notes.append("throttle: vehicle_attitude_setpoint.thrust")
        else:
            raise LogError(f"{src}: no thrust setpoint (vehicle_thrust_setpoint.xyz[2], "
                           "vehicle_attitude_setpoint.thrust_body[2] or .thrust)")
    cmd = np.column_stack([cmd_e[:, 0], cmd_e[:, 1], yaw_rate, thrust])
    return VehicleLog(src, "ulog", t_cmd, cmd, t_state, euler, vel, acc, "throttle", notes)


def _derivative(t, y):
    if len(t) < 3:
        return np.zeros_like(y)
    return np.gradient(y, t)


def _hold(t_query, t, y):
    """Zero-order hold of samples (t, y) at ``t_query`` (the first value before t[0])."""
    i = np.clip(np.searchsorted(t, t_query, side="right") - 1, 0, len(t) - 1)
    return np.asarray(y, float)[i]


# ------------------------------------------------------------------ ROS bags
def _typestore(ros1: bool):
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore
    store = get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.ROS2_HUMBLE)
    store.register(get_types_from_msg(MAV_MSGS_RPYT, RPYT_TYPE))
    return store


def _pick_topic(reader, msgtype, given, option, source):
    topics = {c.topic: c.msgtype for c in reader.connections}
    if given is not None:
        if given not in topics:
            raise LogError(f"{source}: no topic {given!r} ({option}); topics: "
                           f"{', '.join(f'{k} [{v}]' for k, v in sorted(topics.items())) or 'none'}")
        if topics[given] != msgtype:
            raise LogError(f"{source}: topic {given!r} is {topics[given]}, expected {msgtype}")
        return given
    found = sorted(k for k, v in topics.items() if v == msgtype)
    if not found:
        raise LogError(f"{source}: no {msgtype} topic in the bag (topics: "
                       f"{', '.join(f'{k} [{v}]' for k, v in sorted(topics.items())) or 'none'})")
    if len(found) > 1:
        raise LogError(f"{source}: several {msgtype} topics ({', '.join(found)}): choose one "
                       f"with {option}")
    return found[0]


def read_bag(path, cmd_topic: str | None = None, odom_topic: str | None = None) -> VehicleLog:
    """ROS 1 bag or rosbag2 (sqlite3/mcap) through rosbags: RollPitchYawrateThrust + Odometry."""
    from rosbags.highlevel import AnyReader, AnyReaderError
    p = Path(path)
    src = str(p)
    if p.is_file() and p.stat().st_size == 0:
        raise LogError(f"{src}: empty file")
    if p.is_file() and p.suffix in (".db3", ".mcap"):
        p = p.parent                      # a rosbag2 storage file: open its folder
    ros1 = p.suffix == ".bag"
    try:
        reader = AnyReader([p], default_typestore=_typestore(ros1))
        reader.open()
    except Exception as e:            # rosbags raises several unrelated types for bad files
        msg = str(e).splitlines()[0] if str(e) else type(e).__name__
        raise LogError(f"{src}: not a readable ROS bag ({msg})") from None
    try:
        if RPYT_TYPE not in reader.typestore.fielddefs:
            from rosbags.typesys import get_types_from_msg
            reader.typestore.register(get_types_from_msg(MAV_MSGS_RPYT, RPYT_TYPE))
        ct = _pick_topic(reader, RPYT_TYPE, cmd_topic, "--cmd-topic", src)
        ot = _pick_topic(reader, ODOM_TYPE, odom_topic, "--odom-topic", src)
        tc, cmd, ts, q, pv, bv = [], [], [], [], [], []
        conns = [c for c in reader.connections if c.topic in (ct, ot)]
        try:
            for conn, stamp, raw in reader.messages(connections=conns):
                msg = reader.deserialize(raw, conn.msgtype)
                st = msg.header.stamp
                t = st.sec + st.nanosec * 1e-9 if hasattr(st, "nanosec") else st.sec + st.nsec * 1e-9
                if t == 0.0:
                    t = stamp * 1e-9
                if conn.topic == ct:
                    tc.append(t)
                    cmd.append((msg.roll, msg.pitch, msg.yaw_rate, msg.thrust.z))
                else:
                    o = msg.pose.pose.orientation
                    tw = msg.twist.twist.linear
                    ts.append(t)
                    q.append((o.w, o.x, o.y, o.z))
                    bv.append((tw.x, tw.y, tw.z))
        except Exception as e:
            msg = str(e).splitlines()[0] if str(e) else type(e).__name__
            raise LogError(f"{src}: bag data unreadable after {len(tc) + len(ts)} messages "
                           f"(truncated? {msg})") from None
    finally:
        reader.close()
    if not tc or not ts:
        raise LogError(f"{src}: {len(tc)} messages on {ct} and {len(ts)} on {ot} (empty log)")
    tc, cmd, ts = np.array(tc), np.array(cmd, float), np.array(ts)
    R = _quat_rows_to_R(np.array(q, float))
    vel = np.einsum("nij,nj->ni", R, np.array(bv, float))     # twist is in the body frame
    return VehicleLog(src, "bag", tc, cmd, ts, _R_to_euler_rows(R), vel, None, "newton",
                      [f"topics: {ct} (commands), {ot} (odometry; twist in the body frame)"])


# ------------------------------------------------------------------ CSV
def read_csv(path) -> VehicleLog:
    """The documented CSV (:data:`CSV_DOC`)."""
    src = str(path)
    text = Path(path).read_text()
    lines = [ln for ln in text.splitlines() if ln.strip() and not ln.lstrip().startswith("#")]
    if not lines:
        raise LogError(f"{src}: empty CSV (no header row)")
    rows = list(csv.reader(io.StringIO("\n".join(lines))))
    head = [h.strip() for h in rows[0]]
    missing = [c for c in CSV_REQUIRED if c not in head]
    if missing:
        raise LogError(f"{src}: CSV has no column(s) {', '.join(missing)} (header: "
                       f"{', '.join(head)}); see `tavn-gen identify --help-csv`")
    unknown = [c for c in head if c not in CSV_REQUIRED + CSV_OPTIONAL]
    if unknown:
        raise LogError(f"{src}: unknown CSV column(s) {', '.join(unknown)}")
    if "thrust_cmd" not in head and "throttle" not in head:
        raise LogError(f"{src}: CSV needs a thrust_cmd (m/s^2) or a throttle (0..1) column")
    notes = []
    body = rows[1:]
    if body and len(body[-1]) != len(head):
        notes.append(f"last row has {len(body[-1])} of {len(head)} fields (truncated): dropped")
        body = body[:-1]
    if not body:
        raise LogError(f"{src}: CSV has a header but no data rows (empty log)")
    try:
        data = np.array([[float(v) for v in r] for r in body], float)
    except ValueError as e:
        bad = next(i for i, r in enumerate(body) if len(r) != len(head)
                   or not all(_isfloat(v) for v in r))
        raise LogError(f"{src}: data row {bad + 1} is not {len(head)} numbers ({e})") from None
    col = {h: data[:, i] for i, h in enumerate(head)}
    t = col["t"]
    n = len(t)
    nan = np.full(n, np.nan)
    if "throttle" in col:
        thrust, unit = col["throttle"], "throttle"
        if "thrust_cmd" in col:
            notes.append("both throttle and thrust_cmd: fitting the throttle map, thrust_cmd unused")
    else:
        thrust, unit = col["thrust_cmd"], "m/s2"
    cmd = np.column_stack([col["roll_cmd"], col["pitch_cmd"], col.get("yaw_rate_cmd", nan), thrust])
    att = np.column_stack([col["roll"], col["pitch"], col["yaw"]])
    vel = np.column_stack([col["vx"], col["vy"], col["vz"]])
    acc = np.column_stack([col["ax"], col["ay"], col["az"]]) if "ax" in col else None
    return VehicleLog(src, "csv", t.copy(), cmd, t.copy(), att, vel, acc, unit, notes)


def _isfloat(v):
    try:
        float(v)
        return True
    except ValueError:
        return False
