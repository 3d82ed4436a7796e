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
seed, so a trial compares both methods on the same detected goal), sensor noise, gusts.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .camera import Camera
from .config import Config
from .flightlog import FlightLog
from .metrics import compute_metrics, target_pixels
from .observer import CObserver, observer_params
from .rotations import rot_z

METHODS = ("ovs", "pbvs")


class FlightError(RuntimeError):
    """A flight could not be set up or flown (bad method/t_f, planner or plant failure)."""


@dataclass
class FlightResult:
    """One flight: the record at the control ticks, the plan, the metrics."""
    method: str
    t_f: float
    seed: int
    s_nom: float
    x0: np.ndarray
    x_goal: np.ndarray            # the detected goal the vehicle was sent to
    x_goal_true: np.ndarray       # the noise-free goal
    target_world: np.ndarray      # the true tag centre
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

    def pixel_error(self, cfg: Config) -> np.ndarray:
        """(M, 2) true pixel error per tick (NaN when the tag is behind the camera)."""
        pix, _, _ = target_pixels(cfg, self.x_true, self.target_world)
        return pix - self.p_i

    def summary(self) -> dict:
        """JSON-ready: method, t_f, s_nom, metrics, plan info, goal, status counts, wall time."""
        return {"method": self.method, "t_f": self.t_f, "seed": self.seed, "s_nom": self.s_nom,
                "metrics": self.metrics, "plan": self.plan_info, "p_i": self.p_i.tolist(),
                "x_goal": self.x_goal.tolist(), "x_goal_true": self.x_goal_true.tolist(),
                "target_world": self.target_world.tolist(),
                "target_detected": self.target_detected.tolist(),
                "status_counts": self.status_counts, "ticks": int(self.t.size),
                "wall_s": self.wall_s}


def make_plan(cfg: Config, method: str, x0, x_goal, target_world, t_f: float, planner=None):
    """(Trajectory, info) for a method; the one place that chooses the OVS planner.

    OVS is planned once, by the generated C planner when ``planner`` is given (the
    flight's default), else by IPOPT on the same NLP; a C failure falls back to IPOPT.
    """
    from .pbvs import interpolate
    if method == "pbvs":
        traj = interpolate(x0, x_goal, t_f, cfg.planner.N, g=cfg.model.g)
        return traj, {"solver": "interpolation", "success": True, "solve_time_s": 0.0}
    from .binding import TrackerError
    from .planner import solve_ovs, solve_ovs_c
    res, note = None, ""
    if planner is not None:
        try:
            res = solve_ovs_c(planner, cfg, x0, x_goal, target_world, t_f)
        except TrackerError as e:
            note = str(e)
        if res is not None and not res.success:
            note = f"C planner: {res.status}"
    if res is None or not res.success:
        res = solve_ovs(cfg, x0, x_goal, target_world, t_f)
    info = {"solver": res.solver, "success": bool(res.success), "status": str(res.status),
            "iterations": int(res.iterations), "solve_time_s": float(res.solve_time_s),
            "objective": float(res.objective)}
    if note:
        info["fallback_from"] = note
    if not res.success:
        raise FlightError(f"OVS planner failed ({res.solver}: {res.status}) for t_f = {t_f} s")
    return res.trajectory, info


def detected_target(cfg: Config, x_goal, desired_view) -> np.ndarray:
    """The tag centre a goal implies (eq. 3 inverted): p_goal + Rz(ψ_g)(p_CB + R_BC d_T^C)."""
    cam = Camera.from_config(cfg)
    xg = np.asarray(x_goal, float)
    return xg[:3] + rot_z(xg[5]) @ (cam.p_cb + cam.R_bc @ np.asarray(desired_view, float))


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


def fly(cfg: Config, scenario, method: str, t_f: float, seed: int = 0, lib=None, log=None,
        tracker=None, observer=None, init_iterations: int = 10, planner=None) -> FlightResult:
    """Fly one closed-loop flight (see the module docstring); ``log``: a FlightLog or an
    MCAP path (a CSV is written beside it).  ``tracker`` / ``observer`` may be passed to
    reuse loaded objects (the experiment workers do), ``planner`` too (the generated C
    planner, made from the tracker's library when None); ``lib`` is the compiled library."""
    if method not in METHODS:
        raise FlightError(f"method = {method!r}: allowed {', '.join(METHODS)}")
    if not (isinstance(t_f, (int, float)) and math.isfinite(t_f) and t_f > 0):
        raise FlightError(f"t_f = {t_f!r}: must be a finite number of seconds > 0")
    from .plant import Plant, Sensors
    wall0 = time.perf_counter()
    ss = np.random.SeedSequence([int(seed), 0x7A5])
    rng_det, rng_sens, rng_wind, rng_force = (np.random.default_rng(s) for s in ss.spawn(4))

    x0 = scenario.x0
    x_goal, target_true = scenario.goal(cfg, rng_det)
    x_goal_true, _ = scenario.goal(cfg, None)
    target_det = detected_target(cfg, x_goal, scenario.desired_view)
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
            xr, ur = traj.sample(t + k_pred)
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
                pix, front, inimg = target_pixels(cfg, xt[None, :], target_true)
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
    metrics = compute_metrics(cfg, T, XT, U, target_true, t_f, x_goal, statuses=ST,
                              solve_us=US, x_goal_true=x_goal_true, p_i=cam_pi)
    metrics["qp_iter_max"] = int(QI.max())
    codes, counts = np.unique(ST, return_counts=True)
    status_counts = {status_string(int(c)): int(n) for c, n in zip(codes, counts)}
    return FlightResult(method=method, t_f=float(t_f), seed=int(seed), s_nom=s_nom, x0=x0,
                        x_goal=x_goal, x_goal_true=x_goal_true, target_world=target_true,
                        target_detected=target_det, t=T, x_true=XT, x_est=XE, x_ref=XR, u=U,
                        f_ext=F, status=ST, qp_iterations=QI, step_us=US, plan=traj, plan_info=plan_info,
                        metrics=metrics, p_i=cam_pi, wall_s=time.perf_counter() - wall0,
                        status_counts=status_counts)
