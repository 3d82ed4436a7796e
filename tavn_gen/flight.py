"""Closed-loop flight: reference plant ← compiled tracker (ctypes) ← observer ← sensors.

One flight of a scenario with one method (``ovs`` or ``pbvs``) and final time t_f:

1. detection at the start: the goal of eq. 3 perturbed by the scenario's detection noise
   (``Scenario.goal(cfg, rng)``); the target as the vehicle believes it is the tag
   position that goal implies (eq. 3 inverted), the true tag is used only for metrics;
2. the reference: the OVS plan (computed once, :func:`make_plan`) or the PBVS
   interpolation with the planner's N;
3. every control tick (``cfg.observer.dt``, 100 Hz): noisy state estimate → disturbance
   observer (C) update → ``set_disturbance`` → references sampled from the trajectory at
   t + k·dt_pred, k = 0..N (yaw shifted by 2π·n next to the current yaw) → one RTI
   ``step`` → observer predict with the command → plant held at the command for one
   tick (1 kHz inside) with the scenario's wind and external force (Gauss-Markov gusts);
   at start-up (t = 0, hovering) the RTI is first iterated ``init_iterations`` times at
   the initial state, as RTI controllers are initialised, so that the first commands
   come from a converged solution rather than a single iteration from the guess;
4. flight time t_f + ``scenario.extra_time``; metrics (:mod:`tavn_gen.metrics`) over
   [0, t_f], final errors at the last tick.

Random streams (all from ``seed``): detection noise (shared by OVS and PBVS for the same
seed, so a trial compares both methods on the same detected goal), sensor noise, gusts,
and (online re-planning) the re-plan detections.

Beyond the paper: online re-planning and moving targets (``replan_hz > 0``; the default
0 plans once at t = 0, as the paper).  At each re-plan time t_r = j / replan_hz:

* detection: if the true tag (``Scenario.target_at(t_r)``, it may move) is in front of
  the camera and inside the image as seen from the true state, a fresh detection with
  the scenario's detection noise (the same model as at t = 0: the goal of eq. 3 for the
  tag at t_r perturbed by w, the tag it implies); otherwise no detection and the plan
  is kept;
* prediction: :class:`TargetPredictor`, a constant-velocity Kalman filter of the tag
  centre and facing yaw fed with every detection (t = 0 included);
* while t_f − t_r ≥ ``REPLAN_MIN_REMAINING`` (1 s): the goal of eq. 3 for the target
  predicted at the arrival time t_f, moving with its predicted velocity (the terminal
  state x_N of the planner carries that velocity); the OVS plan re-solved by the C
  planner from the current *estimated* state over the remaining t_f − t_r, warm started
  with the previous plan resampled on the new nodes (``set_guess``; a cold retry if the
  warm solve fails).  The C planner's target is static over its horizon: its image term
  uses the target predicted at mid-remaining time t_r + (t_f − t_r)/2.  PBVS re-plans
  are the interpolation from the estimated state to the new goal.  A failed re-plan
  keeps the previous plan and is counted; the planner's solve time (~2 ms) is below a
  control tick, so an accepted plan is used from the tick of its detection;
* after the last plan's end (t_f) the references follow the moving goal: the eq. 3
  hover pose relative to the predicted target, moving with its predicted velocity and
  yaw rate, refreshed at every later detection.

Plan-once flights of a moving target fly to the goal of the t = 0 detection and hover
there (the vehicle does not know that the tag moves); the metrics use the true target
at every tick either way.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .camera import Camera
from .config import Config, ConfigError
from .flightlog import FlightLog
from .goal import goal_pose, goal_state
from .metrics import compute_metrics, target_pixels
from .observer import CObserver, observer_params
from .rotations import wrap_angle
from .detection import (MovingGoal, TargetPredictor, camera_detect, detect, detected_target,
                        detection_std)
from .trajectory import Trajectory

METHODS = ("ovs", "pbvs")
REPLAN_MIN_REMAINING = 1.0     # s: no re-plan when less than this remains before t_f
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


class FlightReference:
    """The tracker's reference in flight time: a plan started at ``t0`` (its time 0) and,
    after its end, ``after`` (a :class:`MovingGoal`) when given, else the plan's hold."""

    def __init__(self, plan: Trajectory, t0: float = 0.0, after: MovingGoal | None = None):
        self.plan, self.t0 = plan, float(t0)
        self.set_after(after)

    @property
    def t_end(self) -> float:
        return self.t0 + self.plan.t_f

    def set_after(self, after: MovingGoal | None) -> None:
        self.after = after
        self.yaw_shift = 0.0
        if after is not None:      # the goal's yaw next to the plan's last yaw
            d = self.plan.x[-1, 5] - after.state(self.t_end)[5]
            self.yaw_shift = 2.0 * math.pi * round(d / (2.0 * math.pi))

    def sample(self, tq):
        tq = np.asarray(tq, float)
        if self.t0 == 0.0 and self.after is None:
            return self.plan.sample(tq)          # plan once: exactly the paper's reference
        x, u = self.plan.sample(tq - self.t0)
        if self.after is not None:
            m = np.atleast_1d(tq > self.t_end)
            if m.any():
                xa, ua = self.after.sample(np.atleast_1d(tq)[m])
                xa[:, 5] += self.yaw_shift
                x, u = np.atleast_2d(x), np.atleast_2d(u)
                x[m], u[m] = xa, ua
                if tq.ndim == 0:
                    x, u = x[0], u[0]
        return x, u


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
    step_us: np.ndarray           # (M,) tracker call time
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


def make_plan(cfg: Config, method: str, x0, x_goal, target_world, t_f: float, planner=None):
    """(Trajectory, info) for a method; the one place that chooses the OVS planner.

    OVS is planned once, by the generated C planner when ``planner`` is given (the
    flight's default), else by IPOPT on the same NLP; a C failure falls back to IPOPT.
    """
    from .pbvs import interpolate
    if method == "pbvs":
        traj = interpolate(x0, x_goal, t_f, cfg.planner.N, g=cfg.model.g)
        return traj, {"solver": "interpolation", "success": True, "solve_time_s": 0.0}
    from .planner import solve_ovs_any
    res, note = solve_ovs_any(cfg, x0, x_goal, target_world, t_f, planner)
    info = {"solver": res.solver, "success": bool(res.success), "status": str(res.status),
            "iterations": int(res.iterations), "solve_time_s": float(res.solve_time_s),
            "objective": float(res.objective)}
    if note:
        info["fallback_from"] = note
    if not res.success:
        # t_f is above the shortest feasible time (the commands check it), yet OVS failed:
        # fly the PBVS poses the planner header promises, and say so in the plan info
        info.update(solver="pbvs-fallback", fallback_used=True,
                    note=f"OVS planner failed ({res.solver}: {res.status}) for t_f = {t_f:g} s;"
                         " flying the PBVS fallback")
        return res.fallback, info
    return res.trajectory, info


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
    import json
    man = out / f"{cfg.prefix}_manifest.json"
    return man.is_file() and json.loads(man.read_text()).get("config_hash") == cfg.hash()


def cache_dir(cfg: Config) -> Path:
    """Where a config that ``generated/<name>/`` was not built from is generated."""
    import os
    root = os.environ.get("TAVN_GEN_CACHE") or Path.home() / ".cache" / "tavn-gen"
    return Path(root) / f"{cfg.name}-{cfg.hash()[:12]}"


def library_path(cfg: Config, lib=None, build: bool = True) -> Path:
    """The compiled library for ``cfg``: ``lib`` if given, else ``generated/<name>/`` when it
    was generated from this very config, else a per-config-hash cache folder (generated
    there when missing, so committed output is never overwritten); compiled with make."""
    if lib is not None:
        return Path(lib)
    from . import codegen
    out = codegen.default_out(cfg)
    if not _built_for(out, cfg):
        out = cache_dir(cfg)
        if not _built_for(out, cfg):
            if not build:
                raise FlightError(f"no library for config {cfg.name!r} (hash {cfg.hash()[:12]}):"
                                  " run `tavn-gen build --build`")
            codegen.generate(cfg, out)
    # make is incremental: this compiles a generated folder whose library is missing or
    # older than its sources, and costs a few ms otherwise
    return codegen.compile_library(out)


def load_controllers(cfg: Config, lib=None):
    """(Tracker, CObserver) from one loaded library (built if needed, see :func:`library_path`)."""
    from .binding import Library, Tracker
    L = lib if isinstance(lib, Library) else Library(library_path(cfg, lib))
    if L.prefix != cfg.prefix:
        raise FlightError(f"library {L.path} has prefix {L.prefix!r}, config wants {cfg.prefix!r}")
    if L.manifest.get("config_hash") != cfg.hash():
        raise FlightError(f"library {L.path} was generated from another config "
                          f"(hash {L.manifest.get('config_hash', '?')[:12]}, config "
                          f"{cfg.hash()[:12]}): rebuild it with `tavn-gen build --build`")
    return Tracker(L), CObserver(L.lib, observer_params(cfg), prefix=cfg.prefix)


def _as_log(log):
    if log is None or isinstance(log, FlightLog):
        return log, False
    p = Path(log)
    return FlightLog(mcap_path=p, csv_path=p.with_suffix(".csv")), True


REPLAN_ITERATIONS = 30   # SQP iteration budget of one re-plan attempt (C planner)


def _replan(cfg, scenario, method, planner, ref, pred, t, t_f, x0, rec):
    """One re-plan at time t from the estimated state x0 (see the module docstring);
    fills ``rec`` and returns the new (Trajectory, accepted) or (None, False)."""
    from .binding import TrackerError
    from .pbvs import interpolate
    from .planner import PlannerError, solve_ovs_c
    cam = Camera.from_config(cfg)
    T = t_f - t
    P_f, v, psi_f, psi_rate = pred.predict(t_f)
    p, yaw = goal_pose(cam, P_f, psi_f, scenario.desired_view)
    xg = goal_state(p, yaw)
    xg[6:9] = MovingGoal(cfg, scenario.desired_view, t_f, P_f, v, psi_f, psi_rate).state(t_f)[6:9]
    P_mid = pred.predict(t + 0.5 * T)[0]
    rec.update(remaining_s=T, goal=xg.tolist(), target_at_t_f=P_f.tolist(),
               target_velocity=v.tolist(), target_mid=P_mid.tolist(), solved=True)
    if method == "pbvs":
        traj = interpolate(x0, xg, T, cfg.planner.N, g=cfg.model.g)
        rec.update(status="interpolation", success=True, iterations=0, solve_ms=0.0,
                   warm=False, cold_retry=False)
        return traj, True
    N = cfg.planner.N
    tn = t + T * np.arange(N + 1) / N
    X, _ = ref.sample(tn)                   # the previous plan on the new nodes
    _, U = ref.sample(tn[:-1])
    X[:, 5] += 2.0 * math.pi * round((x0[5] - X[0, 5]) / (2.0 * math.pi))
    X[0] = x0
    X[-1] = xg
    X[-1, 5] = x0[5] + wrap_angle(xg[5] - x0[5])
    res, err = None, ""
    # a re-plan has a budget (deterministic: SQP iterations, REPLAN_ITERATIONS per
    # attempt); cut short, the planner's best feasible iterate is flown
    planner.set_budget(REPLAN_ITERATIONS)
    try:
        for warm in (True, False):              # warm start; one cold retry on failure
            try:
                if warm:
                    planner.set_guess(X, U)
                res = solve_ovs_c(planner, cfg, x0, xg, P_mid, T, warm=warm)
            except (TrackerError, PlannerError) as e:
                res, err = None, str(e)
                continue
            if res.success or res.cut_short:
                break
    finally:
        planner.set_budget(0)
    ok = res is not None and (res.success or res.cut_short)
    c_ns = getattr(planner, "last_solve_ns", None)
    rec.update(status=res.status if res is not None else f"error: {err}", success=ok,
               iterations=int(res.iterations) if res is not None else -1,
               solve_ms=(c_ns * 1e-6 if res is not None and c_ns is not None else math.nan),
               warm=bool(ok and warm), cold_retry=not warm)
    return (res.trajectory, True) if ok else (None, False)


def fly(cfg: Config, scenario, method: str, t_f: float, seed: int = 0, lib=None, log=None,
        tracker=None, observer=None, init_iterations: int = 10, planner=None,
        replan_hz: float = 0.0) -> FlightResult:
    """Fly one closed-loop flight (see the module docstring); ``log``: a FlightLog or an
    MCAP path (a CSV is written beside it).  ``tracker`` / ``observer`` may be passed to
    reuse loaded objects (the experiment workers do), ``planner`` too (the generated C
    planner, made from the tracker's library when None); ``lib`` is the compiled library.
    ``replan_hz``: 0 plans once at t = 0 (the paper); > 0 re-plans online at that rate
    (module docstring), the records in ``FlightResult.replans``."""
    if method not in METHODS:
        raise FlightError(f"method = {method!r}: allowed {', '.join(METHODS)}")
    if not (isinstance(t_f, (int, float)) and math.isfinite(t_f) and t_f > 0):
        raise FlightError(f"t_f = {t_f!r}: must be a finite number of seconds > 0")
    replan_hz = check_replan_hz(replan_hz)
    from .plant import Plant, Sensors
    wall0 = time.perf_counter()
    ss = np.random.SeedSequence([int(seed), 0x7A5])
    rng_det, rng_sens, rng_wind, rng_force = (np.random.default_rng(s) for s in ss.spawn(4))

    x0 = scenario.x0
    x_goal, target_true = scenario.goal(cfg, rng_det)
    x_goal_true, _ = scenario.goal(cfg, None)
    target_det = detected_target(cfg, x_goal, scenario.desired_view)
    det_std0 = None
    if scenario.detector == "camera":
        found = camera_detect(cfg, scenario, 0.0, x0, x0, rng_det)
        if found is None:
            raise FlightError("the camera does not detect the tag from the start state")
        target_det, facing0, det_std0 = found
        x_goal = goal_state(*goal_pose(Camera.from_config(cfg), target_det, facing0,
                                       scenario.desired_view))
    s_nom = scenario.nominal_speed(x_goal_true, t_f)
    if tracker is None:
        tracker, observer = load_controllers(cfg, lib)
    else:
        tracker.init()                      # a fresh tracker for every flight
        if observer is None:
            observer = CObserver(tracker.L.lib, observer_params(cfg), prefix=cfg.prefix)
    if planner is None and method == "ovs":
        from .binding import Planner
        planner = Planner(tracker.L)
    traj, plan_info = make_plan(cfg, method, x0, x_goal, target_det, t_f, planner)
    ref = FlightReference(traj)
    plans = [(0.0, traj)]
    replans: list = []
    moving = bool(getattr(scenario, "moving", False))
    pred = rng_replan = None
    next_replan = math.inf
    if replan_hz > 0:
        rng_replan = np.random.default_rng(ss.spawn(1)[0])
        pred = TargetPredictor(detection_std(cfg, scenario))
        pred.update(0.0, target_det, float(x_goal[5] - math.pi), det_std0)   # t = 0
        n_replan = 1
        next_replan = 1.0 / replan_hz
    status_string = tracker.L.status_string
    N = tracker.N                           # the compiled horizon and prediction step
    dt_pred = tracker.dt
    dt = cfg.observer.dt
    n_ticks = int(round((t_f + scenario.extra_time) / dt)) + 1
    plant = Plant(cfg)
    plant.reset(x0)
    sensors = Sensors(cfg, seed=int(rng_sens.integers(2 ** 31)), scale=scenario.sensor_noise_scale)
    w, fe = scenario.wind, scenario.external_force
    wind = GaussMarkov(w.mean, w.gust_std, w.gust_tau, dt, rng_wind)
    force = GaussMarkov(fe.constant, fe.gust_std, fe.gust_tau, dt, rng_force)

    T = np.empty(n_ticks)
    PT = np.empty((n_ticks, 3))                 # the true tag centre per tick
    XT, XE, XR = (np.empty((n_ticks, 9)) for _ in range(3))
    U = np.empty((n_ticks, 4))
    F = np.empty((n_ticks, 3))
    ST = np.empty(n_ticks, dtype=int)
    US = np.empty(n_ticks)
    QI = np.empty(n_ticks, dtype=int)
    k_pred = dt_pred * np.arange(N + 1)
    two_pi = 2.0 * math.pi
    yaw_c = float(x0[5])
    startup: list = []
    log, own_log = _as_log(log)
    # p_i of the metrics: the pixel of the desired view d_T^C (the principal point for
    # paper-sim, where it equals cfg.planner.pixel_target, the planner's p_i)
    cam_pi = Camera.from_config(cfg).pixel_of_view(scenario.desired_view)
    try:
        if log is not None:
            log.write_setup(target_true, scenario.target.facing_yaw, traj.x)
        for k in range(n_ticks):
            t = k * dt
            xt = plant.state()
            y = sensors.measure(xt)
            # continuous yaw for the tracker: the measured yaw unwrapped next to the last one
            yaw_c += (y[5] - yaw_c + math.pi) % two_pi - math.pi
            y[5] = yaw_c
            if k == 0:
                observer.reset(y)
            else:
                observer.update(y)
            f_est = observer.force
            tracker.set_disturbance(f_est)
            P_now = scenario.target_at(t) if moving else target_true
            PT[k] = P_now
            if t >= next_replan - 1e-9:
                rec = {"t": t, "detected": False, "solved": False, "accepted": False,
                       "status": "not visible"}
                _, _, vis = target_pixels(cfg, xt[None, :], P_now)
                found = None
                if vis[0]:
                    found = (camera_detect(cfg, scenario, t, xt, y, rng_replan)
                             if scenario.detector == "camera"
                             else (*detect(cfg, scenario, t, rng_replan), None))
                    if found is None:
                        rec["status"] = "not detected"
                if found is not None:
                    P_d, f_d, s_d = found
                    pred.update(t, P_d, f_d, s_d)
                    rec.update(detected=True, target_detected=P_d.tolist(), status="detected")
                    if t_f - t >= REPLAN_MIN_REMAINING - 1e-9:
                        w0 = time.perf_counter()
                        new, ok = _replan(cfg, scenario, method, planner, ref, pred, t, t_f,
                                          y.copy(), rec)
                        rec["wall_ms"] = (time.perf_counter() - w0) * 1e3
                        if ok:
                            ref = FlightReference(new, t0=t)
                            plans.append((t, new))
                        rec["accepted"] = ok
                    if rec["accepted"] or t_f - t < REPLAN_MIN_REMAINING - 1e-9:
                        P_e, v_e, f_e, r_e = pred.predict(t)
                        ref.set_after(MovingGoal(cfg, scenario.desired_view, t, P_e, v_e,
                                                 f_e, r_e))
                replans.append(rec)
                if log is not None:
                    log.write_replan(t, rec, ref.plan.x if rec["accepted"] else None)
                n_replan += 1
                next_replan = n_replan / replan_hz
            xr, ur = ref.sample(t + k_pred)
            shift = two_pi * round((yaw_c - xr[0, 5]) / two_pi)
            if shift:
                xr[:, 5] += shift
            for j in range(N + 1):
                tracker.set_reference(j, xr[j], ur[j] if j < N else None)
            if k == 0:
                # start-up: warm start on the reference, then iterate the RTI to convergence
                # at the (hovering) initial state before the first command is applied
                for j in range(N + 1):
                    tracker.set_guess(j, xr[j], ur[j] if j < N else None)
                startup = [tracker.step_status(y)[0] for _ in range(init_iterations)]
            c0 = time.perf_counter_ns()
            st, u = tracker.step_status(y)
            c1 = time.perf_counter_ns()
            QI[k] = tracker.qp_info()[0]
            observer.predict(u)
            T[k], XT[k], XE[k], XR[k], U[k], F[k], ST[k], US[k] = (
                t, xt, y, xr[0], u, f_est, st, (c1 - c0) * 1e-3)
            if log is not None:
                if moving:
                    log.write_target(t, P_now, float(scenario.facing_at(t)))
                pix, front, inimg = target_pixels(cfg, xt[None, :], P_now)
                log.write_tick(t, xt, y, xr[0], u, f_est, pix[0], cam_pi, bool(front[0]),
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
    plan_info = dict(plan_info, startup_iterations=len(startup),
                     startup_statuses=sorted({int(c) for c in startup}),
                     startup_final_status=int(startup[-1]) if startup else None)
    t_end = float(T[-1])
    if moving:
        x_goal_true = scenario.goal_at(cfg, t_end)
    if replan_hz > 0:
        # the goal the vehicle was last sent to: the (moving) reference at the last tick
        x_goal = ref.sample(np.array([t_end]))[0][0].copy()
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
        replan_solve_ms_median=float(np.median(ms)) if ms else math.nan)
    codes, counts = np.unique(ST, return_counts=True)
    status_counts = {status_string(int(c)): int(n) for c, n in zip(codes, counts)}
    return FlightResult(method=method, t_f=float(t_f), seed=int(seed), s_nom=s_nom, x0=x0,
                        x_goal=x_goal, x_goal_true=x_goal_true, target_world=target_true,
                        target_detected=target_det, t=T, x_true=XT, x_est=XE, x_ref=XR, u=U,
                        f_ext=F, status=ST, qp_iterations=QI, step_us=US, plan=traj, plan_info=plan_info,
                        metrics=metrics, p_i=cam_pi, wall_s=time.perf_counter() - wall0,
                        status_counts=status_counts, replan_hz=replan_hz, replans=replans,
                        target_path=PT if moving else None, plans=plans)
