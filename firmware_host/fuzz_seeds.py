"""Seed inputs for fuzz_runner_parser: valid MAVLink 2 frames (pymavlink) that the runner
accepts, alone and concatenated, so the fuzzer starts past the checksum.
Usage: python fuzz_seeds.py DIR"""
import math
import sys
from pathlib import Path

from pymavlink.dialects.v20 import common as m


def frames():
    mav = m.MAVLink(None, srcSystem=1, srcComponent=1)
    nan_cov = [math.nan] + [0.0] * 20
    yield m.MAVLink_heartbeat_message(m.MAV_TYPE_HEXAROTOR, m.MAV_AUTOPILOT_PX4, 129, 6 << 16,
                                      m.MAV_STATE_ACTIVE, 3).pack(mav)
    for i, t in enumerate((1_000_000, 1_010_000)):
        yield m.MAVLink_odometry_message(t, m.MAV_FRAME_LOCAL_NED, m.MAV_FRAME_BODY_FRD,
                                         1.0 + i, 2.0, -5.0, [1.0, 0.0, 0.0, 0.0], 0.5, 0.0, 0.1,
                                         0.0, 0.0, 0.0, nan_cov, nan_cov, 0, 1, 100).pack(mav)
    yield m.MAVLink_attitude_quaternion_message(1020, 0.9, 0.1, 0.1, 0.4, 0, 0, 0).pack(mav)
    yield m.MAVLink_local_position_ned_message(1020, 1.0, 2.0, -5.0, 0.1, 0.0, 0.0).pack(mav)
    yield m.MAVLink_landing_target_message(1_005_000, 0, m.MAV_FRAME_BODY_FRD, 0, 0, 4.0, 0, 0,
                                           4.0, 0.1, 0.5, [0.5, 0.5, -0.5, 0.5],
                                           m.LANDING_TARGET_TYPE_VISION_FIDUCIAL, 1).pack(mav)


def main(out: str) -> None:
    d = Path(out)
    d.mkdir(parents=True, exist_ok=True)
    fs = list(frames())
    for i, f in enumerate(fs):
        (d / f"seed-frame-{i}").write_bytes(bytes([i & 7]) + f)
    (d / "seed-all").write_bytes(b"\x00" + b"".join(fs))
    (d / "seed-all-lockstep").write_bytes(b"\x02" + b"".join(fs))


if __name__ == "__main__":
    main(sys.argv[1])
