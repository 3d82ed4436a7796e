"""Flight logs: MCAP read back with mcap.reader.make_reader, CSV, and a crash mid-flight."""
import csv
import json
import math

import numpy as np
import pytest
from mcap.reader import make_reader

from tavn_gen.flightlog import CSV_COLUMNS, TOPICS, FlightLog, quat_xyzw, read_mcap
from tavn_gen.rotations import euler_to_quat


def _ticks(log, n, t0=0.0):
    for k in range(n):
        t = t0 + 0.01 * k
        x = np.array([1.0 + t, 2.0, 3.0, 0.01, -0.02, 0.5 + t, 0.1, 0.0, 0.0])
        pix = (np.nan, np.nan) if k == 2 else (380.0 + k, 236.0)
        log.write_tick(t, x, x + 0.001, x * 0, [0.01, -0.02, 0.1, 9.9], [0.1, 0.0, -0.1], pix,
                       (376.0, 240.0), in_front=k != 2, in_view=k != 2, status=0,
                       status_string="ok", solve_us=40.0 + k, qp_iterations=2)


def test_quaternion_matches_rotations():
    for e in [(0.1, -0.2, 2.5), (-0.4, 0.3, -3.0), (0.0, 0.0, 1.57)]:
        q = quat_xyzw(*e)
        w, x, y, z = euler_to_quat(*e)
        s = 1.0 if q["w"] * w >= 0 else -1.0
        assert [q["w"], q["x"], q["y"], q["z"]] == pytest.approx([s * w, s * x, s * y, s * z], abs=1e-12)


def test_mcap_and_csv_round_trip(tmp_path):
    m, c = tmp_path / "f.mcap", tmp_path / "f.csv"
    with FlightLog(m, c, metadata={"method": "ovs"}) as log:
        log.write_setup([5.9, 5.9, 8.0], -1.57, plan_x=np.zeros((4, 9)))
        _ticks(log, 10)
    with open(m, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        schemas = {s.name for s in summary.schemas.values()}
        assert {"foxglove.PoseInFrame", "foxglove.FrameTransform", "foxglove.PosesInFrame"} <= schemas
        assert all(s.encoding == "jsonschema" for s in summary.schemas.values())
        assert {ch.topic for ch in summary.channels.values()} == set(TOPICS)
        assert all(ch.message_encoding == "json" for ch in summary.channels.values())
        meta = list(reader.iter_metadata())
        assert meta[0].metadata == {"method": "ovs"}
    msgs = read_mcap(m)
    assert len(msgs["/pose"]) == 10 and len(msgs["/target"]) == 1 and len(msgs["/plan"]) == 1
    assert [ns for ns, _ in msgs["/command"]] == [round(0.01 * k * 1e9) for k in range(10)]
    ns, pose = msgs["/pose"][3]
    assert pose["frame_id"] == "world"
    assert pose["pose"]["position"]["x"] == pytest.approx(1.03)
    assert pose["timestamp"] == {"sec": 0, "nsec": 30_000_000}
    q = pose["pose"]["orientation"]
    assert math.hypot(q["x"], q["y"], q["z"], q["w"]) == pytest.approx(1.0)
    assert msgs["/pixel_error"][4][1]["error_x"] == pytest.approx(8.0)
    assert msgs["/pixel_error"][2][1]["error_norm"] is None       # behind the camera: null
    assert msgs["/solver"][5][1]["solve_us"] == 45.0
    json.dumps(msgs)                                               # plain JSON throughout
    with open(c, newline="") as f:
        rows = list(csv.reader(f))
    assert rows[0] == CSV_COLUMNS and len(rows) == 11
    r = dict(zip(rows[0], rows[5]))
    assert float(r["t"]) == pytest.approx(0.04) and float(r["thrust_cmd"]) == 9.9
    assert float(r["pixel_error"]) == pytest.approx(math.hypot(8.0, 4.0))


def test_crash_mid_flight_leaves_readable_files(tmp_path):
    m, c = tmp_path / "crash.mcap", tmp_path / "crash.csv"
    with pytest.raises(RuntimeError, match="boom"):
        with FlightLog(m, c) as log:
            _ticks(log, 7)
            raise RuntimeError("boom")
    msgs = read_mcap(m)
    assert len(msgs["/pose"]) == 7 and len(msgs["/solver"]) == 7
    with open(c, newline="") as f:
        assert len(list(csv.reader(f))) == 8
