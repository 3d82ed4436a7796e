"""Closed-loop flight: the reference plant and its sensors around the onboard core in C.

Everything onboard runs in the C core ``firmware_host/tavn_onboard`` (compiled into the
generated library, :class:`tavn_gen.binding.Onboard`): the disturbance observer, the
references sampled from the active plan at t + k·dt_pred with the yaw unwrapped, the
eq. 3 goal from a camera-frame detection, the constant-velocity target filter, the OVS
planner (warm, one cold retry) with PBVS as the fallback, re-planning, the moving goal
after t_f, the mode machine and the RTI start-up iterations.  The host here keeps what
is not onboard: the plant (1 kHz inside a tick) with the scenario's wind and external
force (Gauss-Markov gusts), the noisy state estimate, the detection simulation, logging
and metrics.

One flight of a scenario with one method (``ovs`` or ``pbvs``) and final time t_f, per
control tick k (t = k·``cfg.observer.dt``, 100 Hz):

1. ``set_state(t, y)``: the noisy state estimate y of the true state;
2. detections (the host's camera): at t = 0 the goal of eq. 3 perturbed by the
   scenario's detection noise w (``Scenario.goal(cfg, rng)``) and the tag it implies, or
   (``detector: camera``) the rendered-tag detection seen from x0; with ``replan_hz > 0``
   also at t_r = j / replan_hz when the true tag (``Scenario.target_at``, it may move) is
   in front of the camera and inside the image as seen from the true state: a fresh
   detection with the same model.  The detected tag pose is expressed in the camera
   frame of the estimate y the core holds (p_T^C and the quaternion of R_C_T, OpenCV
   marker frame), so the core reconstructs the same world tag, and given with its std
   (``detection_std`` or the camera's range-dependent one);
3. ``tick(t)``: the command; the plant is held at it for one tick;
4. ``plan_begin(t)`` + ``plan_solve()`` when the core has a plan due (the first detection,
   then at the re-plan rate), its ``plan_end()`` before the tick at t + L·dt.

Latency model (the core: a plan becomes active at the first tick after plan_end): the
planning thread starts after the tick of its detection and its plan is handed over
``plan_latency`` later, rounded up to whole ticks (L ≥ 1; default one control period,
10 ms, above the median C solve of these flights, 1-6 ms; ``"measured"``: the
measured wall time of ``plan_solve`` rounded up, not deterministic; 0: the idealisation
of the Python loop before the core, planned in no time before the tick of its
detection).  With a latency the first plan is flown from t = dt on (tick 0 holds the
start); solves longer than the modelled latency are counted (``replan_over_latency``).

Flight time t_f + ``scenario.extra_time``; metrics (:mod:`tavn_gen.metrics`) over
[0, t_f], final errors at the last tick.  Random streams (all from ``seed``): detection
noise (shared by OVS and PBVS for the same seed, so a trial compares both methods on the
same detected goal), sensor noise, gusts, and (re-planning) the re-plan detections.
Plan-once flights of a moving target fly to the goal of the t = 0 detection and hover
there; the metrics use the true target at every tick either way.
"""
from __future__ import annotations

import ctypes
import math
import typing
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .camera import Camera
from .config import Config, ConfigError, check_tf
from .flightlog import FlightLog
from .metrics import compute_metrics, target_pixels
from .observer import CObserver, observer_params
from .rotations import wrap_angle
from .detection import (camera_detect, camera_frame_detection, detected_target, detection_std,
                        replan_detection)
from .trajectory import Trajectory

METHODS = ("ovs", "pbvs")
REPLAN_HZ_MAX = 20.0           # Hz: at most one re-plan every 5 control ticks


class FlightError(RuntimeError):
    """A flight could not be set up or flown (bad method/t_f, planner or plant failure)."""


def check_replan_hz(replan_hz) -> float:
    """The re-plan rate as a float, or :class:`ConfigError` (a ValueError) naming the range."""
    ok = (not isinstance(replan_hz, bool) and isinstance(replan_hz, (int, float, np.integer,
                                                                      np.floating)))
    v = float(replan_hz) if ok else math.nan
    if not (ok and math.isfinite(v) and 0.0 <= v <= REPLAN_HZ_MAX):
        raise ConfigError(f"replan_hz = {replan_hz!r} is out of range; allowed [0, "
                          f"{REPLAN_HZ_MAX:g}] Hz (0 = plan once at the start, as the paper)")
    return v


@dataclass
class FlightResult:
    """One flight: the record at the control ticks, the plan, the metrics."""
    method: str
    t_f: float
    seed: int
    s_nom: float
    x0: np.ndarray
    x_goal: np.ndarray            # the detected goal the vehicle was sent to (re-planning:
                                  # the last goal estimate, at the last tick)
    x_goal_true: np.ndarray       # the noise-free goal (a moving target: at the last tick)
    target_world: np.ndarray      # the true tag centre (at t = 0)
    target_detected: np.ndarray   # the tag centre implied by the detected goal
    t: np.ndarray                 # (M,)
    x_true: np.ndarray            # (M, 9)
    x_est: np.ndarray             # (M, 9)
    x_ref: np.ndarray             # (M, 9) reference at the tick's time
    u: np.ndarray                 # (M, 4)
    f_ext: np.ndarray             # (M, 3) observer estimate
    status: np.ndarray            # (M,) tracker status
    qp_iterations: np.ndarray     # (M,) active-set iterations of the tracker's QP
    step_us: np.ndarray           # (M,) onboard tick call time (observer, references, RTI step)
    plan: object                  # the Trajectory flown
    plan_info: dict
    metrics: dict
    p_i: np.ndarray               # the desired pixel the metrics measure against
    wall_s: float
    status_counts: dict = field(default_factory=dict)
    replan_hz: float = 0.0
    replans: list = field(default_factory=list)   # one record per re-plan time (see fly)
    target_path: np.ndarray | None = None         # (M, 3) true tag centre per tick (moving)
    plans: list = field(default_factory=list)     # [(t0, Trajectory)] every accepted plan

    def pixel_error(self, cfg: Config) -> np.ndarray:
        """(M, 2) true pixel error per tick (NaN when the tag is behind the camera)."""
        P = self.target_world if self.target_path is None else self.target_path
        pix, _, _ = target_pixels(cfg, self.x_true, P)
        return pix - self.p_i

    def summary(self) -> dict:
        """JSON-ready: method, t_f, s_nom, metrics, plan info, goal, status counts, wall time."""
        return {"method": self.method, "t_f": self.t_f, "seed": self.seed, "s_nom": self.s_nom,
                "metrics": self.metrics, "plan": self.plan_info, "p_i": self.p_i.tolist(),
                "x_goal": self.x_goal.tolist(), "x_goal_true": self.x_goal_true.tolist(),
                "target_world": self.target_world.tolist(),
                "target_detected": self.target_detected.tolist(),
                "status_counts": self.status_counts, "ticks": int(self.t.size),
                "wall_s": self.wall_s, "replan_hz": self.replan_hz, "replans": self.replans,
                "target_final": (self.target_world if self.target_path is None
                                 else self.target_path[-1]).tolist()}


class GaussMarkov:
    """3-axis first-order Gauss-Markov process, exact discretisation at a fixed step."""

    def __init__(self, mean, std: float, tau: float, dt: float, rng: np.random.Generator):
        self.mean = np.asarray(mean, float)
        self.a = math.exp(-dt / tau)
        self.b = std * math.sqrt(1.0 - self.a * self.a)
        self.std = std
        self.rng = rng
        self.g = rng.standard_normal(3) * std if std > 0 else np.zeros(3)

    def next(self) -> np.ndarray:
        v = self.mean + self.g
        if self.std > 0:
            self.g = self.a * self.g + self.b * self.rng.standard_normal(3)
        return v


def _built_for(out: Path, cfg: Config) -> bool:
    """``out`` holds code generated from this config by this very generator."""
    import json
    from .codegen import generator_hash
    man = out / f"{cfg.prefix}_manifest.json"
    if not man.is_file():
        return False
    m = json.loads(man.read_text())
    return m.get("config_hash") == cfg.codegen_hash() and m.get("generator_hash") == generator_hash()


def cache_dir(cfg: Config) -> Path:
    """Where a config that ``generated/<name>/`` was not built from is generated (one folder
    per config and generator: an upgraded tavn-gen never reuses an older build)."""
    import os
    from .codegen import generator_hash
    root = os.environ.get("TAVN_GEN_CACHE") or Path.home() / ".cache" / "tavn-gen"
    return Path(root) / f"{cfg.name}-{cfg.codegen_hash()[:12]}-{generator_hash()[:8]}"


def library_path(cfg: Config, lib=None, build: bool = True) -> Path:
    """The compiled library for ``cfg``: ``lib`` if given, else ``generated/<name>/`` when it
    was generated from this very config, else a per-config-hash cache folder (generated
    there when missing, so committed output is never overwritten); compiled with make,
    in the cache under the folder's lock (:mod:`tavn_gen.folder_lock`)."""
    if lib is not None:
        return Path(lib)
    from . import codegen
    from .folder_lock import folder_lock
    out = codegen.default_out(cfg)
    if _built_for(out, cfg):
        # make is incremental: this compiles a generated folder whose library is missing
        # or older than its sources, and costs a few ms otherwise
        return codegen.compile_library(out)
    out = cache_dir(cfg)
    with folder_lock(out):
        if not _built_for(out, cfg):
            if not build:
                raise FlightError(f"no library for config {cfg.name!r} (hash {cfg.codegen_hash()[:12]}):"
                                  " run `tavn-gen build --build`")
            codegen.generate(cfg, out)
        return codegen.compile_library(out)


def load_controllers(cfg: Config, lib=None):
    """(Tracker, CObserver) from one loaded library (built if needed, see :func:`library_path`)."""
    from .binding import Tracker
    L = checked_library(cfg, lib)
    return Tracker(L), CObserver(L.lib, observer_params(cfg), prefix=cfg.prefix)


def checked_library(cfg: Config, lib=None):
    """The loaded :class:`~tavn_gen.binding.Library` for ``cfg`` (``lib``: a Library, a
    folder, or None for :func:`library_path`), refused when another config made it."""
    from .binding import Library
    L = lib if isinstance(lib, Library) else Library(library_path(cfg, lib))
    if L.prefix != cfg.prefix:
        raise FlightError(f"library {L.path} has prefix {L.prefix!r}, config wants {cfg.prefix!r}")
    if L.manifest.get("config_hash") != cfg.codegen_hash():
        raise FlightError(f"library {L.path} was generated from another config "
                          f"(hash {L.manifest.get('config_hash', '?')[:12]}, config "
                          f"{cfg.codegen_hash()[:12]}): rebuild it with `tavn-gen build --build`")
    return L


def _as_log(log):
    if log is None or isinstance(log, FlightLog):
        return log, False
    p = Path(log)
    return FlightLog(mcap_path=p, csv_path=p.with_suffix(".csv")), True




class FlightWorld(typing.NamedTuple):
    """The host's side of a flight at t = 0 (the world, not the vehicle)."""
    cam: Camera
    x0: np.ndarray
    target_true: np.ndarray     # the true tag centre at t = 0
    x_goal_true: np.ndarray     # the noise-free goal
    det0: tuple                 # the first detection: (target, facing, std)
    s_nom: float
    rng_replan: object          # the re-plan detections' stream (None when planning once)
    n_ticks: int
    plant: object
    sensors: object
    wind: "GaussMarkov"
    force: "GaussMarkov"


def flight_world(cfg: Config, scenario, seed: int, t_f: float, replan_hz: float,
                 dt: float) -> FlightWorld:
    """The world of one flight, shared by the in-process and the runner flight: the seeded
    streams, the detection at t = 0 (the same draws as the paper's detection model, or the
    rendered camera), the plant at x0, the sensors and the wind and force processes."""
    from .plant import Plant, Sensors
    ss = np.random.SeedSequence([int(seed), 0x7A5])
    rng_det, rng_sens, rng_wind, rng_force = (np.random.default_rng(s) for s in ss.spawn(4))
    cam = Camera.from_config(cfg)
    x0 = scenario.x0
    x_goal_det, target_true = scenario.goal(cfg, rng_det)
    x_goal_true, _ = scenario.goal(cfg, None)
    det0 = (detected_target(cfg, x_goal_det, scenario.desired_view),
            float(x_goal_det[5] - math.pi), detection_std(cfg, scenario))
    if scenario.detector == "camera":
        det0 = camera_detect(cfg, scenario, 0.0, x0, x0, rng_det)
        if det0 is None:
            raise FlightError("the camera does not detect the tag from the start state")
    rng_replan = np.random.default_rng(ss.spawn(1)[0]) if replan_hz > 0 else None
    plant = Plant(cfg)
    plant.reset(x0)
    sensors = Sensors(cfg, seed=int(rng_sens.integers(2 ** 31)), scale=scenario.sensor_noise_scale)
    w, fe = scenario.wind, scenario.external_force
    return FlightWorld(cam, x0, target_true, x_goal_true, det0,
                       scenario.nominal_speed(x_goal_true, t_f), rng_replan,
                       int(round((t_f + scenario.extra_time) / dt)) + 1, plant, sensors,
                       GaussMarkov(w.mean, w.gust_std, w.gust_tau, dt, rng_wind),
                       GaussMarkov(fe.constant, fe.gust_std, fe.gust_tau, dt, rng_force))


def onboard_for(cfg: Config, lib=None, tracker=None):
    """The :class:`~tavn_gen.binding.Onboard` core of the flight's library (one per loaded
    library, reused by every flight of a process; re-initialised by :func:`fly`)."""
    from .binding import Onboard
    L = checked_library(cfg, tracker.L if tracker is not None else lib)
    onb = getattr(L, "_onboard", None)
    if onb is None:
        try:
            onb = L._onboard = Onboard(L)
        except (FileNotFoundError, AttributeError) as e:
            raise FlightError(str(e)) from None
    return onb


def _latency_ticks(plan_latency, dt: float, solve_s: float) -> int:
    """Whole ticks from plan_begin to the hand-over (>= 1; 0 only for zero latency)."""
    if plan_latency == "measured":
        return max(1, math.ceil(solve_s / dt - 1e-9))
    return max(1, math.ceil(plan_latency / dt - 1e-9))


def check_plan_latency(plan_latency, dt: float):
    """The modelled planning latency (s, or ``"measured"``); :class:`ConfigError` else."""
    if plan_latency is None:
        return dt
    if plan_latency == "measured":
        return plan_latency
    ok = not isinstance(plan_latency, bool) and isinstance(plan_latency, (int, float))
    if not (ok and math.isfinite(plan_latency) and 0.0 <= plan_latency <= 10.0):
        raise ConfigError(f"plan_latency = {plan_latency!r} is out of range; allowed [0, 10] s "
                          "(rounded up to whole ticks, at least one; 0 = idealised, planned "
                          "before the tick) or 'measured'")
    return float(plan_latency)


def fly(cfg: Config, scenario, method: str, t_f: float, seed: int = 0, lib=None, log=None,
        tracker=None, replan_hz: float = 0.0, onboard=None, plan_latency=None) -> FlightResult:
    """Fly one closed-loop flight through the onboard core (see the module docstring).

    ``log``: a FlightLog or an MCAP path (a CSV is written beside it).  ``onboard``: a
    loaded :class:`~tavn_gen.binding.Onboard` to reuse (else the one of ``tracker``'s or
    ``lib``'s library, see :func:`onboard_for`); the core holds its own observer, planner
    and start-up iterations (``onboard.init_iterations`` of the config, compiled in).
    ``replan_hz``: 0 plans once (the paper); > 0 re-plans online at that rate, the
    records in ``FlightResult.replans``.  ``plan_latency``: see the module docstring."""
    from .binding import ONBOARD_OVS, ONBOARD_PBVS, PLAN_SOLVE
    if method not in METHODS:
        raise FlightError(f"method = {method!r}: allowed {', '.join(METHODS)}")
    t_f = check_tf(t_f, "t_f")
    replan_hz = check_replan_hz(replan_hz)
    dt = cfg.observer.dt
    latency = check_plan_latency(plan_latency, dt)
    wall0 = time.perf_counter()
    cam, x0, target_true, x_goal_true, det0, s_nom, rng_replan, n_ticks, plant, sensors, wind, \
        force = flight_world(cfg, scenario, seed, t_f, replan_hz, dt)
    onb = onboard if onboard is not None else onboard_for(cfg, lib, tracker)
    onb.init()                                   # a fresh core for every flight
    for name, st in (("set_view", onb.set_view(scenario.desired_view)),
                     ("set_mission", onb.set_mission(ONBOARD_OVS if method == "ovs"
                                                     else ONBOARD_PBVS, t_f, replan_hz))):
        if st != 0:
            raise FlightError(f"onboard {name}: status {st}: {onb.status_string(st)}")
    status_string = onb.status_string
    next_det, n_det = (1.0 / replan_hz, 1) if replan_hz > 0 else (math.inf, 0)
    moving = bool(getattr(scenario, "moving", False))

    T = np.empty(n_ticks)
    PT = np.empty((n_ticks, 3))                 # the true tag centre per tick
    XT, XE, XR = (np.empty((n_ticks, 9)) for _ in range(3))
    U = np.empty((n_ticks, 4))
    F = np.empty((n_ticks, 3))
    ST = np.empty(n_ticks, dtype=int)
    US = np.empty(n_ticks)
    QI = np.empty(n_ticks, dtype=int)
    replans: list = []
    plans: list = []
    first = None                                 # (info, solve_s) of the first plan
    target_det = None
    pending = None                               # (tick of plan_end, record, solve_s)
    over_latency = 0
    stats = onb.Stats()
    two_pi = 2.0 * math.pi
    yaw_c = float(x0[5])
    log, own_log = _as_log(log)
    # p_i of the metrics: the pixel of the desired view d_T^C (the principal point for
    # paper-sim, where it equals cfg.planner.pixel_target, the planner's p_i)
    cam_pi = cam.pixel_of_view(scenario.desired_view)

    def give_detection(t, y, found):
        P_d, f_d, s_d = found
        p_c, q_c = camera_frame_detection(cam, y, P_d, f_d)
        st = onb.detection(t, p_c, q_c, s_d)
        if st != 0:
            raise FlightError(f"onboard detection at t = {t:.2f} s: status {st}: "
                              f"{status_string(st)}")

    def finish_plan(t_now):
        nonlocal pending, first
        _, rec, solve_s = pending
        pending = None
        if rec is not None:
            handed.add(id(rec))
        st = onb.plan_end()
        info = onb.plan_info()
        if info["kind"] != PLAN_SOLVE:          # the moving goal refreshed, no solve
            if rec is not None and log is not None:
                log.write_replan(rec["t"], rec, None)
            return
        accepted = bool(info["accepted"])
        traj = None
        if accepted:
            t0, Tp, Xp, Up = onb.plan()
            n = Up.shape[0]
            traj = Trajectory(t=Tp * (np.arange(n + 1) / n), x=Xp, u=Up,
                              u_hover=np.array([0.0, 0.0, 0.0, cfg.model.g]))
            plans.append((t0, traj))
        if info["first"]:
            first = (info, solve_s, st, traj)
            if log is not None:
                log.write_setup(target_true, scenario.target.facing_yaw,
                                traj.x if traj is not None else None)
            return
        if rec is None:
            return
        pbvs = method == "pbvs"
        rec.update(remaining_s=info["remaining"], goal=list(info["goal"]),
                   target_at_t_f=list(info["target_final"]),
                   target_velocity=list(info["target_velocity"]),
                   target_mid=list(info["target_mid"]), solved=True,
                   status="interpolation" if pbvs else status_string(info["status"]),
                   success=accepted, iterations=0 if pbvs else int(info["iterations"]),
                   solve_ms=solve_s * 1e3, warm=bool(info["warm"]),
                   cold_retry=bool(info["cold_retry"]), accepted=accepted,
                   handed_over_t=t_now)
        if log is not None:
            log.write_replan(rec["t"], rec, traj.x if traj is not None else None)

    def plan_now(k, t, rec):
        """The planning thread: begin and solve now, hand over L ticks later."""
        nonlocal pending, over_latency
        if pending is not None:
            return
        st_b, due = onb.plan_begin(t)
        if not due:
            if st_b != 0:
                raise FlightError(f"onboard plan_begin: status {st_b}: {status_string(st_b)}")
            return
        w0 = time.perf_counter()
        onb.plan_solve()
        solve_s = time.perf_counter() - w0
        L_ticks = 0 if zero_latency else _latency_ticks(latency, dt, solve_s)
        if solve_s > max(L_ticks, 1) * dt:
            over_latency += 1
        pending = (k + L_ticks, rec, solve_s)
        if rec is not None:
            rec["wall_ms"] = solve_s * 1e3

    zero_latency = latency == 0.0
    handed: set = set()                          # records whose plan was handed over
    try:
        for k in range(n_ticks):
            t = k * dt
            xt = plant.state()
            y = sensors.measure(xt)
            yaw_c += (y[5] - yaw_c + math.pi) % two_pi - math.pi     # the record's yaw only
            st = onb.set_state(t, y)
            if st != 0:
                raise FlightError(f"onboard set_state: status {st}: {status_string(st)}")
            if pending is not None and k >= pending[0]:
                finish_plan(t)               # handed over: active from this tick
            P_now = scenario.target_at(t) if moving else target_true
            PT[k] = P_now
            rec = None
            if k == 0:
                give_detection(t, y, det0)
                target_det = onb.target(0.0)[0]
            elif t >= next_det - 1e-9:
                found, status = replan_detection(cfg, scenario, t, xt, y, P_now, rng_replan)
                rec = {"t": t, "detected": False, "solved": False, "accepted": False,
                       "status": status}
                if found is not None:
                    give_detection(t, y, found)
                    rec.update(detected=True, target_detected=np.asarray(found[0]).tolist())
                replans.append(rec)
                n_det += 1
                next_det = n_det / replan_hz
            if zero_latency:                 # idealised: planned in no time, before the tick
                plan_now(k, t, rec)
                if pending is not None:
                    finish_plan(t)
            c0 = time.perf_counter_ns()
            st, u = onb.tick(t)
            c1 = time.perf_counter_ns()
            onb.call_raw("stats_get", onb.handle, ctypes.byref(stats))
            x_ref, _, f_est = onb.last_reference()
            QI[k] = stats.last_qp_iterations
            if not zero_latency:
                plan_now(k, t, rec)
            if rec is not None and id(rec) not in handed and (pending is None
                                                               or pending[1] is not rec):
                if rec["detected"] and pending is not None:
                    rec["status"] = "detected (planner busy)"
                if log is not None:             # nothing planned for this detection
                    log.write_replan(rec["t"], rec, None)
            xe = y.copy()
            xe[5] = yaw_c
            T[k], XT[k], XE[k], XR[k], U[k], F[k], ST[k], US[k] = (
                t, xt, xe, x_ref, u, f_est, st, (c1 - c0) * 1e-3)
            if log is not None:
                if moving:
                    log.write_target(t, P_now, float(scenario.facing_at(t)))
                pix, front, inimg = target_pixels(cfg, xt[None, :], P_now)
                log.write_tick(t, xt, xe, x_ref, u, f_est, pix[0], cam_pi, bool(front[0]),
                               bool(inimg[0]), int(st), status_string(int(st)),
                               US[k], int(QI[k]))
            if k + 1 < n_ticks:
                plant.step(u, dt, wind.next(), force.next())
    except Exception as e:
        if log is not None:
            log.close()
        if isinstance(e, FlightError):
            raise
        raise FlightError(f"{method} flight (t_f = {t_f}, seed {seed}) failed at t = "
                          f"{k * dt:.2f} s: {e}") from e
    finally:
        if own_log:
            log.close()
    if first is None:
        raise FlightError(f"{method} flight (t_f = {t_f}, seed {seed}): the core accepted no plan")
    info0, solve0, st0, traj = first
    fallback = bool(info0["fallback"])
    plan_info = {"solver": "interpolation" if method == "pbvs" else
                 ("pbvs fallback" if fallback else "c"),
                 "success": bool(info0["accepted"]) and not fallback,
                 "status": status_string(info0["status"] if method == "ovs" else 0),
                 "iterations": int(info0["iterations"]), "solve_time_s": solve0,
                 "objective": float(info0["objective"]),
                 "startup_iterations": int(cfg.onboard.init_iterations),
                 "startups": int(stats.startups),
                 "startup_final_status": int(stats.startup_last_status)}
    if fallback:
        plan_info["fallback_from"] = f"C planner: {status_string(info0['status'])}"
    t_end = float(T[-1])
    if moving:
        x_goal_true = scenario.goal_at(cfg, t_end)
    if replan_hz > 0:
        # the goal the vehicle was last sent to: the (moving) reference at the last tick
        x_goal = XR[-1].copy()
    else:
        x_goal = np.array(info0["goal"])
    x_goal[5] = wrap_angle(x_goal[5])
    metrics = compute_metrics(cfg, T, XT, U, PT if moving else target_true, t_f, x_goal,
                              statuses=ST, solve_us=US, x_goal_true=x_goal_true, p_i=cam_pi)
    metrics["qp_iter_max"] = int(QI.max())
    solved = [r for r in replans if r["solved"]]
    ms = [r["solve_ms"] for r in solved if math.isfinite(r.get("solve_ms", math.nan))]
    metrics.update(
        n_replans=len(solved), replan_failed=sum(not r["accepted"] for r in solved),
        replan_not_visible=sum(not r["detected"] for r in replans),
        replan_solve_ms_max=max(ms) if ms else math.nan,
        replan_solve_ms_median=float(np.median(ms)) if ms else math.nan,
        replan_over_latency=over_latency, onboard_ticks_off_rate=int(stats.ticks_off_rate),
        onboard_mode_ticks=dict(zip(("waiting", "hold_start", "mission", "hold_goal", "safe"),
                                    (int(v) for v in stats.mode_ticks))))
    codes, counts = np.unique(ST, return_counts=True)
    status_counts = {status_string(int(c)): int(n) for c, n in zip(codes, counts)}
    return FlightResult(method=method, t_f=float(t_f), seed=int(seed), s_nom=s_nom, x0=x0,
                        x_goal=x_goal, x_goal_true=x_goal_true, target_world=target_true,
                        target_detected=target_det, t=T, x_true=XT, x_est=XE, x_ref=XR, u=U,
                        f_ext=F, status=ST, qp_iterations=QI, step_us=US, plan=traj,
                        plan_info=plan_info, metrics=metrics, p_i=cam_pi,
                        wall_s=time.perf_counter() - wall0, status_counts=status_counts,
                        replan_hz=replan_hz, replans=replans,
                        target_path=PT if moving else None, plans=plans)
