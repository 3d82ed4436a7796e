"""Software-in-the-loop: ``tavn_runner`` as a process on loopback UDP, the host plays the
autopilot through pymavlink (a MAVLink implementation this project did not write).

The host side sends HEARTBEAT (offboard / guided and armed), ODOMETRY of the sensor
model's state estimate (NED / FRD, velocity in the body), the camera detections as
LANDING_TARGET (body FRD), and decodes SET_ATTITUDE_TARGET back into the tracker's
command: roll and pitch of the quaternion (ZYX, back in ENU / FLU), the yaw rate
(FRD body z is down: negated) and the thrust through the inverse thrust map.

Clocks: lockstep (``--lockstep``) sends one ODOMETRY per control tick stamped with the
flight time and waits for the SET_ATTITUDE_TARGET stamped with the same time (the
runner's clock is the state's stamp, so the flight is deterministic and faster than real
time); wall clock sends at the control rate in real time and applies the newest command.

The frame conversions here are written independently of ``firmware_host/runner_frames.c``
(matrices M = R_NED_ENU, D = R_FLU_FRD and the quaternion helpers of
:mod:`tavn_gen.rotations`), so a flight through the runner checks both.
"""
from __future__ import annotations

import json
import math
import os
import re
import select
import signal
import socket
import subprocess
import sys
import tempfile
import time
from importlib import resources
from pathlib import Path

import numpy as np

from .config import Config, check_tf
from .rotations import R_to_quat, euler_to_R, quat_to_R, quat_to_euler

M_NED_ENU = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
D_FLU_FRD = np.diag([1.0, -1.0, -1.0])
PX4_OFFBOARD = 6 << 16          # PX4 custom_mode: main mode 6 (offboard) in bits 16..23
PX4_POSCTL = 3 << 16
ARDUCOPTER_GUIDED_NOGPS = 20
MASK_PX4 = 3                    # ignore body roll and pitch rates
MASK_ARDUPILOT = 0


class SILError(RuntimeError):
    """The runner could not be built, started, or stopped answering."""


def mavlink_dialect():
    """pymavlink's MAVLink 2 common dialect module."""
    from pymavlink.dialects.v20 import common
    return common


# ---------------------------------------------------------------- frames (NumPy)
def enu_to_ned(v) -> np.ndarray:
    return M_NED_ENU @ np.asarray(v, float)


def q_enu_flu_to_ned_frd(q) -> np.ndarray:
    """q_NED_FRD of an attitude given as q_ENU_FLU (and back: the same map)."""
    return R_to_quat(M_NED_ENU @ quat_to_R(q) @ D_FLU_FRD)


q_ned_frd_to_enu_flu = q_enu_flu_to_ned_frd


def odometry_fields(x) -> dict:
    """ODOMETRY position (NED), q (NED <- FRD) and body-FRD velocity of a 9-state (ENU/FLU)."""
    x = np.asarray(x, float)
    R_enu = euler_to_R(x[3], x[4], x[5])
    R_ned = M_NED_ENU @ R_enu @ D_FLU_FRD
    p = enu_to_ned(x[0:3])
    v_body = R_ned.T @ enu_to_ned(x[6:9])
    return {"p": p, "q": R_to_quat(R_ned), "v": v_body}


def landing_target_fields(camera, p_T_C, R_C_T) -> dict:
    """LANDING_TARGET x, y, z and q in the body FRD frame of a camera-frame detection."""
    p_B = camera.p_cb + camera.R_bc @ np.asarray(p_T_C, float)
    R_B_T = camera.R_bc @ np.asarray(R_C_T, float)
    return {"p": D_FLU_FRD @ p_B, "q": R_to_quat(D_FLU_FRD @ R_B_T)}


def thrust_coefficients(cfg: Config) -> tuple[float, float]:
    return cfg.onboard.thrust_map.coefficients(cfg.model.g)


def command_from_attitude_target(msg, c0: float, c1: float) -> np.ndarray:
    """The tracker command [roll, pitch, yaw rate, T] a SET_ATTITUDE_TARGET carries."""
    q = q_ned_frd_to_enu_flu(np.asarray(msg.q, float))
    roll, pitch, _ = quat_to_euler(q)
    return np.array([roll, pitch, -float(msg.body_yaw_rate), (float(msg.thrust) - c0) / c1])


# ---------------------------------------------------------------- build
def firmware_dir() -> Path:
    return Path(str(resources.files("tavn_gen.firmware_host")))


def build_runner(gen_dir, out_dir, cc: str = "cc", cflags: str | None = None,
                 python: str | None = None) -> Path:
    """``make -C firmware_host GEN=gen_dir OUT=out_dir runner``; the executable's path."""
    args = ["make", "-C", str(firmware_dir()), f"GEN={Path(gen_dir).resolve()}",
            f"OUT={Path(out_dir).resolve()}", f"CC={cc}", f"PYTHON={python or sys.executable}",
            "-j2", "runner"]
    if cflags is not None:
        args.append(f"CFLAGS={cflags}")
    proc = subprocess.run(args, capture_output=True, text=True)
    if proc.returncode != 0:
        raise SILError(f"building tavn_runner failed:\n{proc.stdout[-2000:]}\n{proc.stderr[-4000:]}")
    return Path(out_dir).resolve() / "tavn_runner"


def runner_for(cfg: Config) -> Path:
    """The runner built against the config's generated folder (built when missing; make
    is incremental), in the per-config cache folder next to the generated library."""
    from .flight import cache_dir, library_path
    from .folder_lock import folder_lock
    gen = library_path(cfg).parent
    with folder_lock(cache_dir(cfg) / "runner"):
        return build_runner(gen, cache_dir(cfg) / "runner")


# ---------------------------------------------------------------- the process
class RunnerProcess:
    """``tavn_runner`` on 127.0.0.1 (a port the kernel picks), sending to our socket.

    A context manager: the process is always terminated (then killed) on exit."""

    def __init__(self, exe, args=(), start_timeout: float = 10.0, prefix=()):
        self.exe, self.args, self.start_timeout = Path(exe), list(args), start_timeout
        self.prefix = list(prefix)          # e.g. an emulator: ["qemu-aarch64", "-L", ...]
        self.proc = None
        self.sock = None
        self.addr = None
        self.stats_path = None
        self.stdout = ""
        self.stderr = ""

    def __enter__(self) -> "RunnerProcess":
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 22)
        self.sock.bind(("127.0.0.1", 0))
        port = self.sock.getsockname()[1]
        fd, self.stats_path = tempfile.mkstemp(prefix="tavn_runner_stats_", suffix=".json")
        os.close(fd)
        cmd = [*self.prefix, str(self.exe), "--udp", "127.0.0.1:0", "--peer", f"127.0.0.1:{port}",
               "--stats-json", self.stats_path, *self.args]
        try:
            self.proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                         text=True)
            line = self._read_line(self.start_timeout)
            m = re.search(r"port (\d+)", line)
            if not m:
                raise SILError(f"tavn_runner did not start ({' '.join(cmd)}): {line!r} "
                               f"{self.proc.stderr.read() if self.proc.poll() is not None else ''}")
            self.addr = ("127.0.0.1", int(m.group(1)))
        except BaseException:
            self.close()
            raise
        return self

    def _read_line(self, timeout: float) -> str:
        r, _, _ = select.select([self.proc.stdout], [], [], timeout)
        return self.proc.stdout.readline() if r else ""

    def alive(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    def stop(self, sig=signal.SIGTERM, timeout: float = 10.0) -> tuple[int, str, dict]:
        """Signal the runner, wait for it; (exit code, stdout, statistics JSON)."""
        if self.alive():
            self.proc.send_signal(sig)
        try:
            out, err = self.proc.communicate(timeout=timeout)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            out, err = self.proc.communicate()
            raise SILError(f"tavn_runner did not exit within {timeout} s of signal {sig}")
        self.stdout, self.stderr = out, err
        stats = {}
        try:
            text = Path(self.stats_path).read_text()
            stats = json.loads(text) if text.strip() else {}
        except (OSError, ValueError):
            stats = {}
        return self.proc.returncode, out, stats

    def close(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout=5)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        if self.proc is not None:
            for f in (self.proc.stdout, self.proc.stderr):
                if f is not None:
                    f.close()
        if self.sock is not None:
            self.sock.close()
            self.sock = None
        if self.stats_path and os.path.exists(self.stats_path):
            os.unlink(self.stats_path)
            self.stats_path = None

    def __exit__(self, *exc) -> None:
        self.close()


# ---------------------------------------------------------------- the autopilot side
class Autopilot:
    """The autopilot's end of the link, in pymavlink: frames out, frames in."""

    def __init__(self, sock, addr, sysid: int = 1, compid: int = 1, autopilot: str = "px4"):
        mav = mavlink_dialect()
        self.mavlink = mav
        self.sock, self.addr = sock, addr
        self.sysid, self.compid, self.autopilot = sysid, compid, autopilot
        self.tx = mav.MAVLink(None, srcSystem=sysid, srcComponent=compid)
        self.rx = mav.MAVLink(None)
        self.rx.robust_parsing = True

    def pack(self, msg) -> bytes:
        b = msg.pack(self.tx)
        self.tx.seq = (self.tx.seq + 1) % 256
        return b

    def heartbeat(self, offboard: bool = True, armed: bool = True, mode: int | None = None):
        m = self.mavlink
        base = m.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (m.MAV_MODE_FLAG_SAFETY_ARMED if armed else 0)
        if self.autopilot == "px4":
            custom = PX4_OFFBOARD if offboard else (PX4_POSCTL if mode is None else mode)
            ap = m.MAV_AUTOPILOT_PX4
        else:
            custom = ARDUCOPTER_GUIDED_NOGPS if offboard else (0 if mode is None else mode)
            ap = m.MAV_AUTOPILOT_ARDUPILOTMEGA
        return m.MAVLink_heartbeat_message(m.MAV_TYPE_HEXAROTOR, ap, base, custom,
                                           m.MAV_STATE_ACTIVE, 3)

    def odometry(self, t: float, x):
        m = self.mavlink
        f = odometry_fields(x)
        nan_cov = [math.nan] + [0.0] * 20
        return m.MAVLink_odometry_message(
            int(round(t * 1e6)), m.MAV_FRAME_LOCAL_NED, m.MAV_FRAME_BODY_FRD,
            *f["p"].tolist(), f["q"].tolist(), *f["v"].tolist(), 0.0, 0.0, 0.0,
            nan_cov, nan_cov, 0, m.MAV_ESTIMATOR_TYPE_AUTOPILOT, 100)

    def landing_target(self, t: float, camera, p_T_C, R_C_T):
        m = self.mavlink
        f = landing_target_fields(camera, p_T_C, R_C_T)
        d = float(np.linalg.norm(f["p"]))
        return m.MAVLink_landing_target_message(
            int(round(t * 1e6)), 0, m.MAV_FRAME_BODY_FRD, 0.0, 0.0, d, 0.0, 0.0,
            *f["p"].tolist(), f["q"].tolist(), m.LANDING_TARGET_TYPE_VISION_FIDUCIAL, 1)

    def send(self, *msgs) -> int:
        data = b"".join(self.pack(msg) for msg in msgs)
        self.sock.sendto(data, self.addr)
        return len(data)

    def send_bytes(self, data: bytes) -> None:
        self.sock.sendto(data, self.addr)

    def receive(self, timeout: float = 0.0) -> list:
        """Every message in the datagrams waiting (after waiting up to ``timeout`` for one)."""
        out = []
        wait = timeout
        while True:
            r, _, _ = select.select([self.sock], [], [], wait)
            if not r:
                return out
            data = self.sock.recv(65536)
            msgs = self.rx.parse_buffer(data)
            if msgs:
                out.extend(msgs)
            wait = 0.0


class ProcessOnboard:
    """The onboard core behind tavn_runner, with the calls a host flight makes
    (``set_state``, ``detection``, ``plan_step``, ``tick``): the state and detections
    of a tick go out as one datagram at ``tick`` and the answer is that tick's
    SET_ATTITUDE_TARGET (lockstep: ``tick`` waits for the answer stamped t).  Wall clock
    (``lockstep=False``): ``tick`` waits until the wall time of t, sends, and returns the
    newest command received (the level hover before the first)."""

    def __init__(self, cfg: Config, exe, method: str, t_f: float, replan_hz: float = 0.0,
                 autopilot: str = "px4", desired_view=None, meas_std=None,
                 answer_timeout: float = 20.0, lockstep: bool = True, plan_ticks: int = 1,
                 prefix=(), runner_args=()):
        from .camera import Camera
        self.cfg, self.camera = cfg, Camera.from_config(cfg)
        self.c0, self.c1 = thrust_coefficients(cfg)
        self.lockstep = bool(lockstep)
        args = (["--lockstep", "--plan-ticks", str(int(plan_ticks))] if self.lockstep else []) + [
            "--method", method, "--tf", repr(float(t_f)), "--replan", repr(float(replan_hz)),
                 "--autopilot", autopilot]
        if desired_view is not None:
            args += ["--view", ",".join(repr(float(v)) for v in desired_view)]
        if meas_std is not None:
            args += ["--meas-std", ",".join(repr(float(v)) for v in meas_std)]
        self.mask = MASK_PX4 if autopilot == "px4" else MASK_ARDUPILOT
        self.proc = RunnerProcess(exe, args + list(runner_args), prefix=prefix)
        self.answer_timeout = answer_timeout
        self.pending: list = []
        self.state = None
        self.next_hb = 0.0
        self.frames_in = 0
        self.mask_errors = 0
        self.stats: dict = {}
        self.exit_code = None
        self.wall0 = None
        self.u_last = np.array([0.0, 0.0, 0.0, cfg.model.g])

    def __enter__(self) -> "ProcessOnboard":
        self.proc.__enter__()
        self.ap = Autopilot(self.proc.sock, self.proc.addr,
                            autopilot="px4" if self.mask == MASK_PX4 else "ardupilot")
        return self

    def __exit__(self, *exc) -> None:
        try:
            if self.proc.alive() and exc[0] is None:
                self.exit_code, _, self.stats = self.proc.stop()
        finally:
            self.proc.close()

    def set_state(self, t: float, x) -> int:
        self.state = (float(t), np.array(x, float))
        return 0

    def detection(self, t: float, p_T_C, q_C_T, meas_std=None) -> int:
        self.pending.append(self.ap.landing_target(t, self.camera, p_T_C, quat_to_R(q_C_T)))
        return 0

    def plan_step(self, t: float) -> int:
        return 0                  # the lockstep runner plans inline, before its tick

    def tick(self, t: float):
        """(status 0, command) for the tick at t: the state (set_state) and the pending
        detections go out, the runner's SET_ATTITUDE_TARGET for this time comes back."""
        if self.state is None:
            raise SILError("tick before any state")
        msgs = []
        if t >= self.next_hb - 1e-9:
            msgs.append(self.ap.heartbeat(True, True))
            self.next_hb = t + 1.0
        msgs += self.pending
        self.pending = []
        msgs.append(self.ap.odometry(self.state[0], self.state[1]))
        if not self.lockstep:
            return self._tick_wall(t, msgs)
        self.ap.send(*msgs)
        want = int(t * 1000.0 + 0.5)
        deadline = time.monotonic() + self.answer_timeout
        while True:
            left = deadline - time.monotonic()
            if left <= 0 or not self.proc.alive():
                raise SILError(f"no SET_ATTITUDE_TARGET from tavn_runner for t = {t:.3f} s "
                               f"(alive: {self.proc.alive()})")
            for msg in self.ap.receive(min(left, 0.5)):
                self.frames_in += 1
                if msg.get_type() == "SET_ATTITUDE_TARGET" and msg.time_boot_ms == want:
                    if msg.type_mask != self.mask:
                        self.mask_errors += 1
                    return 0, command_from_attitude_target(msg, self.c0, self.c1)


    def _tick_wall(self, t: float, msgs):
        if self.wall0 is None:
            self.wall0 = time.monotonic() - t
        delay = self.wall0 + t - time.monotonic()
        if delay > 0:
            time.sleep(delay)
        self.ap.send(*msgs)
        for msg in self.ap.receive(0.0):
            self.frames_in += 1
            if msg.get_type() == "SET_ATTITUDE_TARGET":
                if msg.type_mask != self.mask:
                    self.mask_errors += 1
                self.u_last = command_from_attitude_target(msg, self.c0, self.c1)
        return 0, self.u_last.copy()


# ---------------------------------------------------------------- a host flight
def plan_ticks_for(plan_latency, dt: float) -> int:
    """The runner's ``--plan-ticks`` for the host's latency model (None: one tick)."""
    from .flight import ConfigError, check_plan_latency
    lat = check_plan_latency(plan_latency, dt)
    if lat == "measured":
        raise ConfigError("plan_latency = 'measured' is not deterministic and has no lockstep "
                          "equivalent in tavn_runner; give seconds (rounded up to ticks)")
    return 0 if lat == 0.0 else max(1, math.ceil(lat / dt - 1e-9))


def fly_process(cfg: Config, scenario, method: str, t_f: float, seed: int = 0,
                replan_hz: float = 0.0, lockstep: bool = True, exe=None,
                autopilot: str = "px4", plan_latency=None, prefix=(), runner_args=()):
    """One flight of :func:`tavn_gen.flight.fly` with the onboard half in ``tavn_runner``.

    The host half is the same as in-process, draw for draw: the plant, sensors, gusts and
    the detections (at t = 0 and at the re-plan times), in the order set_state →
    detection → tick; the runner (``--plan-ticks 1``) hands a plan over one tick after
    the tick of its detection, the host simulation's default latency model.  Not
    observable over MAVLink and so not in the result: the references, the observer's
    f_ext, the tracker's per-tick status and QP iterations (the runner's exit statistics
    give the count of ticks with a nonzero status, ``metrics["tracker_failures"]``) and
    the plan itself; ``x_goal`` is the eq. 3 goal of the last detection the runner got.
    The detection std goes to the runner once (``--meas-std``, the scenario's
    ``detection_std``): a rendered-camera flight's range-dependent std is not carried.
    ``lockstep=False`` flies in real time (the runner on its own clock).  ``prefix``: a
    command the runner is started under (an emulator for a cross-built runner);
    ``runner_args``: more tavn_runner options (e.g. ``["--rt"]``)."""
    from .detection import camera_frame_detection, detection_std, replan_detection
    from .flight import FlightError, FlightResult, METHODS, check_replan_hz, flight_world
    from .goal import goal_pose, goal_state
    from .metrics import compute_metrics
    from .rotations import wrap_angle
    if method not in METHODS:
        raise FlightError(f"method = {method!r}: allowed {', '.join(METHODS)}")
    t_f = check_tf(t_f, "t_f")
    replan_hz = check_replan_hz(replan_hz)
    dt = cfg.observer.dt
    plan_ticks = plan_ticks_for(plan_latency, dt)
    exe = Path(exe) if exe is not None else runner_for(cfg)
    wall0 = time.perf_counter()
    cam, x0, target_true, x_goal_true, det0, s_nom, rng_replan, n_ticks, plant, sensors, wind, \
        force = flight_world(cfg, scenario, seed, t_f, replan_hz, dt)
    next_det, n_det = (1.0 / replan_hz, 1) if replan_hz > 0 else (math.inf, 0)
    moving = bool(getattr(scenario, "moving", False))
    T = np.empty(n_ticks)
    PT = np.empty((n_ticks, 3))
    XT, XE = np.empty((n_ticks, 9)), np.empty((n_ticks, 9))
    U = np.empty((n_ticks, 4))
    US = np.empty(n_ticks)
    replans: list = []
    last_det = det0
    two_pi = 2.0 * math.pi
    yaw_c = float(x0[5])
    cam_pi = cam.pixel_of_view(scenario.desired_view)
    onb = ProcessOnboard(cfg, exe, method, t_f, replan_hz, autopilot=autopilot,
                         desired_view=scenario.desired_view,
                         meas_std=detection_std(cfg, scenario), lockstep=lockstep,
                         plan_ticks=plan_ticks, prefix=prefix, runner_args=runner_args)
    k = 0
    with onb:
        try:
            for k in range(n_ticks):
                t = k * dt
                xt = plant.state()
                y = sensors.measure(xt)
                yaw_c += (y[5] - yaw_c + math.pi) % two_pi - math.pi
                onb.set_state(t, y)
                P_now = scenario.target_at(t) if moving else target_true
                PT[k] = P_now
                found = None
                if k == 0:
                    found = det0
                elif t >= next_det - 1e-9:
                    found, status = replan_detection(cfg, scenario, t, xt, y, P_now,
                                                     rng_replan)
                    rec = {"t": t, "detected": False, "status": status}
                    if found is not None:
                        rec.update(detected=True, target_detected=np.asarray(found[0]).tolist())
                    replans.append(rec)
                    n_det += 1
                    next_det = n_det / replan_hz
                if found is not None:
                    p_c, q_c = camera_frame_detection(cam, y, found[0], found[1])
                    onb.detection(t, p_c, q_c)
                    last_det = found
                c0 = time.perf_counter_ns()
                _, u = onb.tick(t)
                US[k] = (time.perf_counter_ns() - c0) * 1e-3
                xe = y.copy()
                xe[5] = yaw_c
                T[k], XT[k], XE[k], U[k] = t, xt, xe, u
                if k + 1 < n_ticks:
                    plant.step(u, dt, wind.next(), force.next())
        except (SILError, OSError) as e:
            raise FlightError(f"{method} SIL flight (t_f = {t_f}, seed {seed}) failed at t = "
                              f"{k * dt:.2f} s: {e}") from e
    st = onb.stats
    if onb.exit_code != 0 or not st:
        raise FlightError(f"tavn_runner exited with {onb.exit_code} and no statistics")
    p_g, yaw_g = goal_pose(cam, last_det[0], last_det[1], scenario.desired_view)
    x_goal = goal_state(p_g, yaw_g)
    x_goal[5] = wrap_angle(x_goal[5])
    if moving:
        x_goal_true = scenario.goal_at(cfg, float(T[-1]))
    metrics = compute_metrics(cfg, T, XT, U, PT if moving else target_true, t_f, x_goal,
                              statuses=np.zeros(n_ticks, int), solve_us=US,
                              x_goal_true=x_goal_true, p_i=cam_pi)
    solves = int(st.get("plans_made", 0)) + int(st.get("plans_failed", 0))
    metrics.update(tracker_failures=int(st.get("tick_status_nonzero", 0)),
                   runner=st, mask_errors=onb.mask_errors, qp_iter_max=-1,  # not on the wire
                   n_replans=max(0, solves - 1), replan_failed=int(st.get("plans_failed", 0)),
                   replan_not_visible=sum(not r["detected"] for r in replans),
                   replan_solve_ms_median=math.nan, replan_solve_ms_max=math.nan)
    nan9 = np.full((n_ticks, 9), math.nan)
    plan_info = {"solver": "tavn_runner", "success": int(st.get("plans_fallback", 0)) == 0,
                 "solve_time_s": math.nan, "fallback": int(st.get("plans_fallback", 0))}
    return FlightResult(method=method, t_f=float(t_f), seed=int(seed), s_nom=s_nom, x0=x0,
                        x_goal=x_goal, x_goal_true=x_goal_true, target_world=target_true,
                        target_detected=np.asarray(det0[0], float), t=T, x_true=XT, x_est=XE,
                        x_ref=nan9, u=U, f_ext=np.full((n_ticks, 3), math.nan),
                        status=np.zeros(n_ticks, int), qp_iterations=np.zeros(n_ticks, int),
                        step_us=US, plan=None, plan_info=plan_info, metrics=metrics, p_i=cam_pi,
                        wall_s=time.perf_counter() - wall0,
                        status_counts={"runner ticks nonzero": metrics["tracker_failures"]},
                        replan_hz=replan_hz, replans=replans,
                        target_path=PT if moving else None, plans=[])
