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


# ------------------------------------------------------------------ helpers for the flights
def is_safe(m, c01, safe_thrust):
    """The level safe command: identity roll/pitch, no yaw rate, the safe hover throttle."""
    c0, c1 = c01
    u = sil.command_from_attitude_target(m, c0, c1)
    return (abs(u[0]) < 1e-6 and abs(u[1]) < 1e-6 and m.body_yaw_rate == 0.0
            and abs(m.thrust - (c0 + c1 * safe_thrust)) < 1e-6)


def commands(got):
    return [(t, m) for t, m in got if m.get_type() == "SET_ATTITUDE_TARGET"]


def test_state_loss_gives_the_safe_command_within_the_timeout_then_recovers(runner_exe, cfg, c01):
    timeout = cfg.onboard.state_timeout
    safe_thrust = cfg.model.g if cfg.onboard.safe_thrust is None else cfg.onboard.safe_thrust
    phases = {}
    with sil.RunnerProcess(runner_exe) as rp:
        ap = sil.Autopilot(rp.sock, rp.addr)
        t_base = time.monotonic()

        def state(k, now, x):
            msgs = [ap.heartbeat(True, True)] if k % 10 == 0 else []
            if x is not None:
                msgs.append(ap.odometry(time.monotonic() - t_base + 100.0, x))
            if msgs:
                ap.send(*msgs)

        def drifting(k, now):      # 0.5 m/s east of the hold point: the tracker tilts back
            x = hover_state(p=(1.0 + 0.5 * now, 2.0, 5.0))
            x[6] = 0.5
            state(k, now, x)

        got = run_for(ap, 1.0, drifting)
        phases["lost"] = time.monotonic() - t_base
        got += [(t + 1.0, m) for t, m in run_for(ap, 0.6, lambda k, now: state(k, now, None))]
        phases["back"] = time.monotonic() - t_base
        got += [(t + 1.6, m) for t, m in
                run_for(ap, 0.8, lambda k, now: state(k, now, hover_state(p=(3.0, 2.0, 5.0))))]
        rc, out, st = rp.stop()
    assert rc == 0, out
    check_output([m for _, m in got], cfg, c01)
    cmd = commands(got)
    before = [m for t, m in cmd if 0.5 < t < phases["lost"]]
    assert before and not any(is_safe(m, c01, safe_thrust) for m in before)
    slack = 3 * 0.01 + 0.05                     # three ticks and the scheduling of a busy machine
    lost = [(t, m) for t, m in cmd if phases["lost"] < t < phases["back"]]
    first_safe = next(t for t, m in lost if is_safe(m, c01, safe_thrust))
    assert first_safe - phases["lost"] <= timeout + slack
    assert all(is_safe(m, c01, safe_thrust) for t, m in lost if t > phases["lost"] + timeout + slack)
    after = [(t, m) for t, m in cmd if t > phases["back"]]
    first_back = next(t for t, m in after if not is_safe(m, c01, safe_thrust))
    assert first_back - phases["back"] <= slack
    assert not any(is_safe(m, c01, safe_thrust) for t, m in after if t > phases["back"] + slack)
    assert 0.6 - timeout - slack <= st["mode_s"]["safe"] <= 0.6 + slack
    assert st["final_mode"] == "hold_start"


def _camera_detection(cam, x, P, facing):
    """p_T^C and q_C_T of a tag at P facing ``facing`` (OpenCV marker frame: z out of the
    face, y up), written here from the camera pose (not the core's inverse)."""
    from tavn_gen.rotations import R_to_quat
    R_IC, t_IC = cam.camera_pose(np.asarray(x, float))
    c, s = math.cos(facing), math.sin(facing)
    R_IT = np.array([[-s, 0.0, c], [c, 0.0, s], [0.0, 1.0, 0.0]])
    return R_IC.T @ (np.asarray(P) - t_IC), R_to_quat(R_IC.T @ R_IT)


START = np.array([8.0, -12.0, 14.0, 0.0, 0.0, 1.918, 0.0, 0.0, 0.0])
TAG = np.array([5.948112675780602, 5.908813041766038, 7.971919426697325])
FACING = 1.57 - math.pi


def _fly_modes(runner_exe, cfg, schedule, args=()):
    """Hover at START with the tag in view; HEARTBEAT (offboard, armed) per phase of
    ``schedule`` [(seconds, offboard, armed)]; (frames out, statistics)."""
    from tavn_gen.camera import Camera
    from tavn_gen.rotations import quat_to_R
    cam = Camera.from_config(cfg)
    p_c, q_c = _camera_detection(cam, START, TAG, FACING)
    got = []
    with sil.RunnerProcess(runner_exe, list(args)) as rp:
        ap = sil.Autopilot(rp.sock, rp.addr)
        t_base = time.monotonic()
        for seconds, offboard, armed in schedule:
            def send(k, now, offboard=offboard, armed=armed):
                t_ap = time.monotonic() - t_base + 100.0
                msgs = [ap.heartbeat(offboard, armed)] if k % 10 == 0 else []
                if k % 10 == 5:
                    msgs.append(ap.landing_target(t_ap, cam, p_c, quat_to_R(q_c)))
                msgs.append(ap.odometry(t_ap, START))
                ap.send(*msgs)
            got += run_for(ap, seconds, send)
        rc, out, st = rp.stop()
    assert rc == 0, out
    return [m for _, m in got], st, out


def test_no_mission_unless_offboard_and_armed(runner_exe, cfg, c01):
    msgs, st, _ = _fly_modes(runner_exe, cfg, [(1.5, False, True)])   # armed, position mode
    check_output(msgs, cfg, c01)                 # and no COMMAND_LONG: it never arms or switches
    mav = sil.mavlink_dialect()
    hbs = [m for m in msgs if m.get_type() == "HEARTBEAT"]      # 1 Hz, as an onboard controller
    assert len(hbs) == 2 and all(m.type == mav.MAV_TYPE_ONBOARD_CONTROLLER
                                 and m.get_srcComponent() == mav.MAV_COMP_ID_ONBOARD_COMPUTER
                                 for m in hbs)
    assert st["missions"] == 0 and st["plans_due"] == 0 and st["mode_s"]["mission"] == 0
    assert st["detections_accepted"] >= 10 and st["final_mode"] == "hold_start"
    msgs, st, _ = _fly_modes(runner_exe, cfg, [(1.5, True, False)])   # offboard, disarmed
    assert st["missions"] == 0 and st["plans_due"] == 0


def test_mission_in_offboard_and_hold_when_it_leaves(runner_exe, cfg, c01):
    msgs, st, out = _fly_modes(runner_exe, cfg, [(0.5, False, True), (1.5, True, True),
                                                 (0.5, False, True)])
    check_output(msgs, cfg, c01)
    assert st["missions"] == 1 and st["plans_made"] >= 1, out
    assert st["mode_s"]["mission"] >= 1.0
    assert st["holds"] == 1 and st["final_mode"] == "hold_start"


def test_arm_and_mode_requests_only_when_asked(runner_exe, cfg):
    msgs, _, _ = _fly_modes(runner_exe, cfg, [(2.5, False, False)], ["--arm", "--set-mode"])
    longs = [m for m in msgs if m.get_type() == "COMMAND_LONG"]
    mav = sil.mavlink_dialect()
    kinds = {m.command for m in longs}
    assert kinds == {mav.MAV_CMD_COMPONENT_ARM_DISARM, mav.MAV_CMD_DO_SET_MODE}
    assert all(m.target_system == 1 and m.target_component == 1 for m in longs)
    mode = [m for m in longs if m.command == mav.MAV_CMD_DO_SET_MODE]
    assert all(m.param2 == 6 for m in mode)              # PX4 main mode offboard


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_signal_gives_a_clean_exit_with_statistics(runner_exe, sig):
    with sil.RunnerProcess(runner_exe) as rp:
        ap = sil.Autopilot(rp.sock, rp.addr)
        run_for(ap, 0.5, lambda k, now: ap.send(ap.heartbeat(), ap.odometry(100 + now,
                                                                             hover_state())))
        rc, out, st = rp.stop(sig)
    assert rc == 0
    for text in ("tick time median", "p99", "max", "deadline misses", "frames in",
                 "frames out", "dropped: crc", "plans: made", "failed", "fallen back",
                 "time per mode: waiting"):
        assert text in out, (text, out)
    assert 30 <= st["ticks"] <= 80 and st["states_accepted"] >= 30
    assert st["frames_out"] >= st["ticks"]              # a command per tick (+ heartbeats)
    assert math.isclose(sum(st["mode_s"].values()), st["ticks"] / st["rate_hz"], rel_tol=1e-6)


def test_help_documents_every_option(runner_exe):
    import re
    import subprocess
    src = (sil.firmware_dir() / "tavn_runner.c").read_text()
    parse = src[src.index("static int parse_options"):src.index("/* ---", src.index("static int parse_options"))]
    options = set(re.findall(r'"(--[a-z0-9-]+)"', parse))
    assert len(options) >= 20
    text = subprocess.run([str(runner_exe), "--help"], capture_output=True, text=True,
                          check=True).stdout
    missing = [o for o in sorted(options) if o not in text]
    assert not missing, missing
    bad = subprocess.run([str(runner_exe), "--tf", "nan"], capture_output=True, text=True)
    assert bad.returncode == 2 and "--tf" in bad.stderr
