"""tavn_runner over loopback UDP, driven by pymavlink: bad input, state loss, offboard
etiquette, signals.  The runner is built here into a tmp dir (make -C firmware_host)."""
import math
import shutil
import signal
import struct
import sys
import time

import numpy as np
import pytest

from tavn_gen import sil
from tavn_gen.rotations import quat_to_euler

pytestmark = [pytest.mark.compiler,
              pytest.mark.skipif(shutil.which("make") is None, reason="needs make")]

STRICT = "-std=c99 -O2 -fno-math-errno -Wall -Wextra -Wpedantic -Werror"


@pytest.fixture(scope="session")
def runner_exe(neo_build, tmp_path_factory):
    """tavn_runner built warning-free (-Werror) against the session's generated folder."""
    out = tmp_path_factory.getbasetemp() / "tavn_runner_build"
    return sil.build_runner(neo_build, out, cflags=STRICT)


@pytest.fixture
def c01(cfg):
    return sil.thrust_coefficients(cfg)


def hover_state(p=(1.0, 2.0, 5.0), yaw=0.3):
    return np.array([*p, 0.0, 0.0, yaw, 0.0, 0.0, 0.0])


def check_output(msgs, cfg, c01, allowed=("SET_ATTITUDE_TARGET", "HEARTBEAT")):
    """Every frame the runner sent decodes, is one of ``allowed``, finite and in limits."""
    c0, c1 = c01
    lo, hi = cfg.u_min, cfg.u_max
    n = 0
    for m in msgs:
        kind = m.get_type()
        assert kind in allowed, f"unexpected frame from the runner: {m}"
        if kind != "SET_ATTITUDE_TARGET":
            continue
        n += 1
        vals = [*m.q, m.body_roll_rate, m.body_pitch_rate, m.body_yaw_rate, m.thrust]
        assert all(math.isfinite(v) for v in vals), m
        assert abs(np.linalg.norm(m.q) - 1.0) < 1e-5
        assert 0.0 <= m.thrust <= 1.0
        u = sil.command_from_attitude_target(m, c0, c1)
        eps = 1e-5
        assert lo[0] - eps <= u[0] <= hi[0] + eps and lo[1] - eps <= u[1] <= hi[1] + eps, u
        assert lo[2] - eps <= u[2] <= hi[2] + eps, u
        assert m.type_mask == sil.MASK_PX4 and m.body_roll_rate == 0 and m.body_pitch_rate == 0
        # the throttle of a thrust inside the limits, or clamped at 1
        assert lo[3] - 1e-3 <= u[3] <= hi[3] + 1e-3 or m.thrust == 1.0, u
    return n


def run_for(link, seconds, send=None, rate=100.0):
    """Receive for ``seconds`` (calling send(k, t) at ``rate``); every message with its time."""
    got = []
    t0 = time.monotonic()
    k = 0
    while True:
        now = time.monotonic() - t0
        if now >= seconds:
            return got
        if send is not None and now >= k / rate:
            send(k, now)
            k += 1
        for m in link.receive(max(0.0, min((k / rate) - now, 0.01))):
            got.append((time.monotonic() - t0, m))


# ------------------------------------------------------------------ bad input
KINDS = ("valid", "crc", "truncated", "garbage", "unknown", "foreign", "old", "nan",
         "absurd", "bitflip")


def _frames(ap, rng, i0, n, t_us, counts):
    """Frames i0 .. i0 + n - 1 stamped around t_us: valid ones from the autopilot, and
    each kind of bad one in turn (mutated at random)."""
    good_state = ap.odometry(t_us * 1e-6, hover_state())
    out = []
    for i in range(i0, i0 + n):
        kind = KINDS[i % len(KINDS)]
        t_us += 1
        counts[kind] = counts.get(kind, 0) + 1
        if kind == "valid":
            if i % 200 == 0:
                counts["heartbeat"] = counts.get("heartbeat", 0) + 1
                out.append(ap.pack(ap.heartbeat(True, True)))
            else:
                x = hover_state(p=rng.uniform(-5, 5, 3))
                out.append(ap.pack(ap.odometry(t_us * 1e-6, x)))
        elif kind == "crc":
            b = bytearray(ap.pack(ap.odometry(t_us * 1e-6, hover_state())))
            b[-1] ^= 0x5A
            out.append(bytes(b))
        elif kind == "truncated":
            b = ap.pack(ap.odometry(t_us * 1e-6, hover_state()))
            out.append(b[:int(rng.integers(1, len(b) - 1))])
        elif kind == "garbage":
            g = rng.integers(0, 256, int(rng.integers(1, 60)), dtype=np.uint8).tobytes()
            out.append(g.replace(b"\xfd", b"\x00"))
        elif kind == "unknown":
            payload = rng.integers(0, 256, 10, dtype=np.uint8).tobytes()
            hdr = bytes([0xFD, len(payload), 0, 0, i % 256, 1, 1]) + struct.pack("<I", 0xABCDE)[:3]
            out.append(hdr + payload + b"\x00\x00")
        elif kind == "foreign":
            other = sil.Autopilot(ap.sock, ap.addr, sysid=42)
            out.append(other.pack(other.odometry(t_us * 1e-6, hover_state())))
        elif kind == "old":
            out.append(ap.pack(ap.odometry((t_us - 50_000) * 1e-6, hover_state())))  # older
        elif kind == "nan":
            x = hover_state()
            x[int(rng.integers(0, 9))] = math.nan
            out.append(ap.pack(ap.odometry(t_us * 1e-6, x)))
        elif kind == "absurd":
            x = hover_state(p=(1e6, 0.0, 0.0))
            out.append(ap.pack(ap.odometry(t_us * 1e-6, x)))
        else:                                                           # random bit flips
            src = good_state if i % 3 else ap.heartbeat(True, True)
            b = bytearray(ap.pack(src))
            for _ in range(int(rng.integers(1, 4))):
                j = int(rng.integers(0, len(b)))
                b[j] ^= 1 << int(rng.integers(0, 8))
            out.append(bytes(b))
    return out


def test_100k_bad_frames_no_crash_and_every_frame_out_is_valid(runner_exe, cfg, c01):
    rng = np.random.default_rng(7)
    n_frames = 100_000
    with sil.RunnerProcess(runner_exe) as rp:
        ap = sil.Autopilot(rp.sock, rp.addr)
        got = []
        counts = {}
        sent = 0
        t0 = time.monotonic()
        per = 25
        for j in range(0, n_frames, per):
            t_us = 10_000_000 + int((time.monotonic() - t0) * 1e6)    # the autopilot's clock
            data = b"".join(_frames(ap, rng, j, per, t_us, counts))
            ap.send_bytes(data)
            sent += len(data)
            if (j // per) % 40 == 0:          # let the runner keep up; collect its output
                got.extend(ap.receive(0.002))
            assert time.monotonic() - t0 < 40, "fuzzing took too long"
        got.extend(ap.receive(0.3))
        assert rp.alive(), "tavn_runner died under bad input"
        rc, out, st = rp.stop()
    assert rc == 0, out
    assert st["bytes_in"] == sent                     # every byte reached the parser
    n_cmd = check_output(got, cfg, c01)
    assert n_cmd >= 50                                # it kept commanding throughout
    d = st["drops"]
    for reason in ("crc", "truncated", "garbage", "unknown_id", "foreign_sysid", "out_of_order",
                   "nonfinite", "absurd"):
        assert d[reason] >= 100, (reason, d)
    # the valid frames among them were taken, not dropped
    n_states = counts["valid"] - counts["heartbeat"]
    assert 0.99 * n_states <= st["states_accepted"] <= n_states + counts["bitflip"], (st, counts)
    assert st["heartbeats_accepted"] >= 0.99 * counts["heartbeat"]
    assert "garbage" in out and "tick time median" in out
