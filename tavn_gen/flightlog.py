"""Flight logs users can open: MCAP (Foxglove, PlotJuggler) and CSV (a spreadsheet).

MCAP: JSON-encoded messages with JSON schemas; ``log_time`` = simulated time in ns.

=================  =======================  ==============================================
topic              schema                   content
=================  =======================  ==============================================
/pose              foxglove.PoseInFrame     true body pose in ``world`` (ENU)
/pose_estimate     foxglove.PoseInFrame     the noisy state estimate the controller saw
/reference         foxglove.PoseInFrame     the tracker's reference at the current time
/tf                foxglove.FrameTransform  world → base_link (true), for the 3D panel
/target            foxglove.PoseInFrame     the true tag centre and facing (at t = 0; a
                                            moving target: also at every tick)
/plan              foxglove.PosesInFrame    the reference trajectory's nodes (at t = 0,
                                            and at each accepted online re-plan)
/replan            tavn.Replan              each online re-plan: detection, predicted
                                            target and goal, planner status and time
/command           tavn.Command             u = roll, pitch, yaw-rate, thrust commands
/pixel_error       tavn.PixelError          target pixel, error to p_i, in view / in front
/solver            tavn.SolverStats         tracker status, call time, QP iterations, f_ext
/state             tavn.State               true and estimated 9-states, velocity
=================  =======================  ==============================================

CSV: one row per control tick (see :data:`CSV_COLUMNS`).

Both files are written as the flight goes and closed in ``finally`` (use the log as a
context manager): a flight that raises still leaves readable files with every tick
flown up to the error.  MCAP chunks are small (64 kB) so that little is buffered.
"""
from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import numpy as np

from .config import CONTROL_ORDER, STATE_ORDER

_NUM = {"type": "number"}
_TIME = {"type": "object", "properties": {"sec": {"type": "integer", "minimum": 0},
                                          "nsec": {"type": "integer", "minimum": 0}}}
_VEC3 = {"type": "object", "properties": {k: _NUM for k in "xyz"}}
_QUAT = {"type": "object", "properties": {k: _NUM for k in "xyzw"}}
_POSE = {"type": "object", "properties": {"position": _VEC3, "orientation": _QUAT}}

SCHEMAS = {
    "foxglove.PoseInFrame": {
        "title": "foxglove.PoseInFrame", "type": "object",
        "properties": {"timestamp": _TIME, "frame_id": {"type": "string"}, "pose": _POSE}},
    "foxglove.PosesInFrame": {
        "title": "foxglove.PosesInFrame", "type": "object",
        "properties": {"timestamp": _TIME, "frame_id": {"type": "string"},
                       "poses": {"type": "array", "items": _POSE}}},
    "foxglove.FrameTransform": {
        "title": "foxglove.FrameTransform", "type": "object",
        "properties": {"timestamp": _TIME, "parent_frame_id": {"type": "string"},
                       "child_frame_id": {"type": "string"}, "translation": _VEC3,
                       "rotation": _QUAT}},
    "tavn.Command": {
        "title": "tavn.Command", "type": "object",
        "description": "high-level command: roll, pitch (rad), yaw rate (rad/s), mass-normalised thrust (m/s^2)",
        "properties": {"t": _NUM, **{k: _NUM for k in CONTROL_ORDER},
                       "roll_cmd_deg": _NUM, "pitch_cmd_deg": _NUM}},
    "tavn.PixelError": {
        "title": "tavn.PixelError", "type": "object",
        "description": "true projection of the target centre; error = pixel - p_i (px)",
        "properties": {"t": _NUM, "u": _NUM, "v": _NUM, "error_x": _NUM, "error_y": _NUM,
                       "error_norm": _NUM, "in_front": {"type": "boolean"},
                       "in_view": {"type": "boolean"}}},
    "tavn.SolverStats": {
        "title": "tavn.SolverStats", "type": "object",
        "properties": {"t": _NUM, "status": {"type": "integer"}, "status_string": {"type": "string"},
                       "solve_us": _NUM, "qp_iterations": {"type": "integer"},
                       "f_ext_x": _NUM, "f_ext_y": _NUM, "f_ext_z": _NUM}},
    "tavn.Replan": {
        "title": "tavn.Replan", "type": "object",
        "description": "an online re-plan (tavn_gen.flight): the detection, the constant-velocity "
                       "prediction of the target, the new goal and the planner's outcome",
        "properties": {"t": _NUM, "detected": {"type": "boolean"},
                       "solved": {"type": "boolean"}, "accepted": {"type": "boolean"},
                       "status": {"type": "string"}, "iterations": {"type": "integer"},
                       "solve_ms": _NUM, "remaining_s": _NUM, "target_detected": _VEC3,
                       "target_at_t_f": _VEC3, "target_velocity": _VEC3, "goal": _POSE}},
    "tavn.State": {
        "title": "tavn.State", "type": "object",
        "properties": {"t": _NUM, "true": {"type": "object", "properties": {k: _NUM for k in STATE_ORDER}},
                       "estimate": {"type": "object", "properties": {k: _NUM for k in STATE_ORDER}}}},
}

TOPICS = {"/pose": "foxglove.PoseInFrame", "/pose_estimate": "foxglove.PoseInFrame",
          "/reference": "foxglove.PoseInFrame", "/tf": "foxglove.FrameTransform",
          "/target": "foxglove.PoseInFrame", "/plan": "foxglove.PosesInFrame",
          "/replan": "tavn.Replan", "/command": "tavn.Command", "/pixel_error": "tavn.PixelError",
          "/solver": "tavn.SolverStats", "/state": "tavn.State"}

CSV_COLUMNS = (["t"] + [f"true_{k}" for k in STATE_ORDER] + [f"est_{k}" for k in STATE_ORDER]
               + [f"ref_{k}" for k in STATE_ORDER] + list(CONTROL_ORDER)
               + ["f_ext_x", "f_ext_y", "f_ext_z", "pixel_u", "pixel_v", "pixel_error_x",
                  "pixel_error_y", "pixel_error", "in_view", "status", "status_string",
                  "solve_us", "qp_iterations"])


def quat_xyzw(roll: float, pitch: float, yaw: float) -> dict:
    """ZYX Euler angles → quaternion as Foxglove wants it ({x, y, z, w})."""
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return {"x": sr * cp * cy - cr * sp * sy, "y": cr * sp * cy + sr * cp * sy,
            "z": cr * cp * sy - sr * sp * cy, "w": cr * cp * cy + sr * sp * sy}


def _stamp(t: float) -> dict:
    ns = int(round(max(t, 0.0) * 1e9))
    return {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000}


def _pose(x) -> dict:
    return {"position": {"x": float(x[0]), "y": float(x[1]), "z": float(x[2])},
            "orientation": quat_xyzw(float(x[3]), float(x[4]), float(x[5]))}


def _num(v):
    """JSON has no NaN: non-finite numbers become null."""
    v = float(v)
    return v if math.isfinite(v) else None


class FlightLog:
    """Writes a flight tick by tick to MCAP and/or CSV; use as a context manager."""

    def __init__(self, mcap_path: str | Path | None = None, csv_path: str | Path | None = None,
                 metadata: dict | None = None):
        self.mcap_path = Path(mcap_path) if mcap_path else None
        self.csv_path = Path(csv_path) if csv_path else None
        self._mcap_file = self._writer = self._csv_file = self._csv = None
        self._channels: dict[str, int] = {}
        self._seq = 0
        self.ticks = 0
        try:
            if self.mcap_path is not None:
                from mcap.writer import CompressionType, Writer
                self.mcap_path.parent.mkdir(parents=True, exist_ok=True)
                self._mcap_file = open(self.mcap_path, "wb")
                self._writer = Writer(self._mcap_file, chunk_size=64 * 1024,
                                      compression=CompressionType.ZSTD)
                self._writer.start(profile="", library="tavn-gen")
                schema_ids = {name: self._writer.register_schema(
                    name=name, encoding="jsonschema", data=json.dumps(s).encode())
                    for name, s in SCHEMAS.items()}
                for topic, sname in TOPICS.items():
                    self._channels[topic] = self._writer.register_channel(
                        topic=topic, message_encoding="json", schema_id=schema_ids[sname])
                if metadata:
                    self._writer.add_metadata("tavn-gen", {k: str(v) for k, v in metadata.items()})
            if self.csv_path is not None:
                self.csv_path.parent.mkdir(parents=True, exist_ok=True)
                self._csv_file = open(self.csv_path, "w", newline="")
                self._csv = csv.writer(self._csv_file)
                self._csv.writerow(CSV_COLUMNS)
        except BaseException:
            self.close()
            raise

    def __enter__(self) -> "FlightLog":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def _msg(self, topic: str, t: float, payload: dict) -> None:
        ns = int(round(max(t, 0.0) * 1e9))
        self._writer.add_message(self._channels[topic], log_time=ns, publish_time=ns,
                                 data=json.dumps(payload, separators=(",", ":")).encode(),
                                 sequence=self._seq)
        self._seq += 1

    def write_setup(self, target_world, facing_yaw: float, plan_x=None) -> None:
        """The target and the reference trajectory's nodes, at t = 0."""
        if self._writer is None:
            return
        P = np.asarray(target_world, float)
        self._msg("/target", 0.0, {"timestamp": _stamp(0.0), "frame_id": "world",
                                   "pose": _pose([P[0], P[1], P[2], 0.0, 0.0, facing_yaw])})
        if plan_x is not None:
            self._msg("/plan", 0.0, {"timestamp": _stamp(0.0), "frame_id": "world",
                                     "poses": [_pose(x) for x in np.asarray(plan_x, float)]})

    def write_target(self, t: float, target_world, facing_yaw: float) -> None:
        """The true tag pose at time t (a moving target)."""
        if self._writer is None:
            return
        P = np.asarray(target_world, float)
        self._msg("/target", t, {"timestamp": _stamp(t), "frame_id": "world",
                                 "pose": _pose([P[0], P[1], P[2], 0.0, 0.0, facing_yaw])})

    def write_replan(self, t: float, info: dict, plan_x=None) -> None:
        """One online re-plan (``info``: a record of ``FlightResult.replans``) and, when the
        new plan was accepted, its nodes on ``/plan`` at time t."""
        if self._writer is None:
            return
        t = float(t)

        def vec(key):
            v = info.get(key)
            return None if v is None else {k: _num(c) for k, c in zip("xyz", v)}
        g = info.get("goal")
        self._msg("/replan", t, {
            "t": t, "detected": bool(info.get("detected")), "solved": bool(info.get("solved")),
            "accepted": bool(info.get("accepted")), "status": str(info.get("status", "")),
            "iterations": int(info.get("iterations", -1)),
            "solve_ms": _num(info.get("solve_ms", math.nan)),
            "remaining_s": _num(info.get("remaining_s", math.nan)),
            "target_detected": vec("target_detected"), "target_at_t_f": vec("target_at_t_f"),
            "target_velocity": vec("target_velocity"),
            "goal": _pose(g) if g is not None else None})
        if plan_x is not None:
            self._msg("/plan", t, {"timestamp": _stamp(t), "frame_id": "world",
                                   "poses": [_pose(x) for x in np.asarray(plan_x, float)]})

    def write_tick(self, t: float, x_true, x_est, x_ref, u, f_ext, pixel, p_i, in_front: bool,
                   in_view: bool, status: int, status_string: str, solve_us: float,
                   qp_iterations: int = -1) -> None:
        """One control tick (pixel is NaN when the target is behind the camera)."""
        t = float(t)
        ex, ey = float(pixel[0]) - p_i[0], float(pixel[1]) - p_i[1]
        en = math.hypot(ex, ey) if in_front else math.nan
        if self._writer is not None:
            st = _stamp(t)
            self._msg("/pose", t, {"timestamp": st, "frame_id": "world", "pose": _pose(x_true)})
            self._msg("/pose_estimate", t, {"timestamp": st, "frame_id": "world", "pose": _pose(x_est)})
            self._msg("/reference", t, {"timestamp": st, "frame_id": "world", "pose": _pose(x_ref)})
            pose = _pose(x_true)
            self._msg("/tf", t, {"timestamp": st, "parent_frame_id": "world",
                                 "child_frame_id": "base_link", "translation": pose["position"],
                                 "rotation": pose["orientation"]})
            cmd = {k: float(v) for k, v in zip(CONTROL_ORDER, u)}
            cmd.update(t=t, roll_cmd_deg=math.degrees(u[0]), pitch_cmd_deg=math.degrees(u[1]))
            self._msg("/command", t, cmd)
            self._msg("/pixel_error", t, {"t": t, "u": _num(pixel[0]), "v": _num(pixel[1]),
                                          "error_x": _num(ex), "error_y": _num(ey),
                                          "error_norm": _num(en), "in_front": bool(in_front),
                                          "in_view": bool(in_view)})
            self._msg("/solver", t, {"t": t, "status": int(status), "status_string": status_string,
                                     "solve_us": _num(solve_us), "qp_iterations": int(qp_iterations),
                                     "f_ext_x": _num(f_ext[0]), "f_ext_y": _num(f_ext[1]),
                                     "f_ext_z": _num(f_ext[2])})
            self._msg("/state", t, {"t": t,
                                    "true": {k: float(v) for k, v in zip(STATE_ORDER, x_true)},
                                    "estimate": {k: float(v) for k, v in zip(STATE_ORDER, x_est)}})
        if self._csv is not None:
            row = [repr(t)] + [repr(float(v)) for v in (*x_true, *x_est, *x_ref, *u, *f_ext)]
            row += [repr(float(pixel[0])), repr(float(pixel[1])), repr(ex), repr(ey), repr(en),
                    int(bool(in_view)), int(status), status_string, repr(float(solve_us)),
                    int(qp_iterations)]
            self._csv.writerow(row)
        self.ticks += 1

    def close(self) -> None:
        """Finish the MCAP (summary, index) and flush the CSV; safe to call twice."""
        try:
            if self._writer is not None:
                w, self._writer = self._writer, None
                w.finish()
        finally:
            if self._mcap_file is not None:
                f, self._mcap_file = self._mcap_file, None
                f.close()
            if self._csv_file is not None:
                f, self._csv_file = self._csv_file, None
                self._csv = None
                f.close()


def read_mcap(path: str | Path) -> dict[str, list[tuple[int, dict]]]:
    """All messages of a flight MCAP by topic: {topic: [(log_time_ns, decoded JSON), ...]}."""
    from mcap.reader import make_reader
    out: dict[str, list] = {}
    with open(path, "rb") as f:
        reader = make_reader(f)
        for schema, channel, message in reader.iter_messages(log_time_order=True):
            out.setdefault(channel.topic, []).append((message.log_time, json.loads(message.data)))
    return out
