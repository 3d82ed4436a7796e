"""The paper-sim experiment (paper section V): both methods × the scenario's t_f values ×
seeded trials, in parallel through the standard library's process pool.

Trial i uses seed ``seed + i`` for both methods, so OVS and PBVS of a trial fly to the
same detected goal with the same sensor noise and gusts.  Each worker process loads the
compiled library once (tracker + observer) and reuses it for all its flights.

``results.json`` (:func:`run_experiment` returns the same dict)::

    {"scenario", "config", "config_hash", "library", "seed", "trials", "jobs", "wall_s",
     "definitions": {...},                       # what each field means (metrics docstring)
     "runs": [{"method", "t_f", "s_nom", "trials",
               "avg_px", "max_px", "avg_px_x", "avg_px_y", "rms_thrust", "rms_roll_deg",
               "rms_pitch_deg", "rms_yawrate", "in_view_frac", "final_pos_err",
               "final_yaw_err", "tracker_failures", "step_us_median", "step_us_p99",
               ...extras (n_behind, final_pos_err_true, qp_iter_max, plan_time_s,
               flight_wall_s),
               "per_trial": [{"seed", <the same fields>}, ...]}, ...],
     "paper": {t_f: {...}}}                     # the paper's figures (docs/design.md §6)

Fields are means over trials (NaN-aware); ``tracker_failures`` is the mean count of
failure ticks per flight.

Beyond the paper: ``replan_values`` (``tavn-gen experiment --replan HZ [HZ ...]``) flies
every (method, t_f, trial) once per re-plan rate (0 = plan once, always included), the
same seeds for all rates; each run then carries ``replan_hz`` and the re-plan counts
(``n_replans``, ``replan_failed``, ``replan_not_visible``, ``replan_solve_ms_*``), and
``final_pos_err_true`` is the error to the true (for a moving target: moving) goal at
the last tick.  The default (plan once only) flies and reports exactly as before.
"""
from __future__ import annotations

import json
import math
import os
import sys
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path

import numpy as np

from .config import Config, check_tf
from .flight import (METHODS, check_plan_latency, check_replan_hz, fly, library_path,
                     load_controllers)
from .metrics import EXTRA_FIELDS, RESULT_FIELDS, mean_over_trials

# The paper's numbers (tables I and II, docs/design.md §6), keyed by t_f.
PAPER = {
    10.2: dict(s_nom=2.01, ovs_avg_px=32.5, pbvs_avg_px=89.2, ovs_max_px=55.05, pbvs_max_px=145.36,
               ovs_rms_thrust=10.8, pbvs_rms_thrust=10.56, ovs_rms_roll_deg=0.15,
               pbvs_rms_roll_deg=0.11, ovs_rms_pitch_deg=0.08, pbvs_rms_pitch_deg=0.075,
               ovs_rms_yawrate=0.34, pbvs_rms_yawrate=0.33),
    7.5: dict(s_nom=2.73, ovs_avg_px=45.03, pbvs_avg_px=109.4, ovs_max_px=76.91, pbvs_max_px=199.21,
              ovs_rms_thrust=10.95, pbvs_rms_thrust=10.79, ovs_rms_roll_deg=0.31,
              pbvs_rms_roll_deg=0.25, ovs_rms_pitch_deg=0.33, pbvs_rms_pitch_deg=0.29,
              ovs_rms_yawrate=0.43, pbvs_rms_yawrate=0.46),
    6.6: dict(s_nom=3.10, ovs_avg_px=55.2, pbvs_avg_px=125.2, ovs_max_px=98.76, pbvs_max_px=223.67,
              ovs_rms_thrust=11.21, pbvs_rms_thrust=10.98, ovs_rms_roll_deg=0.5,
              pbvs_rms_roll_deg=0.43, ovs_rms_pitch_deg=1.47, pbvs_rms_pitch_deg=0.38,
              ovs_rms_yawrate=0.49, pbvs_rms_yawrate=0.48),
    5.1: dict(s_nom=4.02, ovs_avg_px=62.5, pbvs_avg_px=146.9, ovs_max_px=115.64, pbvs_max_px=323.78,
              ovs_rms_thrust=11.54, pbvs_rms_thrust=11.13, ovs_rms_roll_deg=0.9,
              pbvs_rms_roll_deg=0.75, ovs_rms_pitch_deg=1.82, pbvs_rms_pitch_deg=0.69,
              ovs_rms_yawrate=0.61, pbvs_rms_yawrate=0.60),
}

SERIES_FIELDS = ("t", "pixel_error", "position")


class ExperimentError(RuntimeError):
    """A flight of the experiment failed (the message names method, t_f and seed)."""


def json_safe(obj):
    """Replace NaN/Inf by None and NumPy scalars/arrays by Python types (strict JSON)."""
    if isinstance(obj, dict):
        return {str(k): json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [json_safe(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return json_safe(obj.tolist())
    if isinstance(obj, (np.integer,)):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        v = float(obj)
        return v if math.isfinite(v) else None
    return obj


# --------------------------------------------------------------------------- workers
_W: dict = {}


def _init_worker(cfg: Config, scenario, lib: str, runner_exe=None) -> None:
    """Per process: load the library once (tracker and observer); ``runner_exe``: fly
    through tavn_runner in lockstep instead (:func:`tavn_gen.sil.fly_process`)."""
    _W["cfg"], _W["scenario"] = cfg, scenario
    _W["tracker"], _W["observer"] = load_controllers(cfg, lib)
    _W["runner_exe"] = runner_exe


def _fly_one(method: str, t_f: float, seed: int, keep_series: bool,
             replan_hz: float = 0.0, plan_latency=None) -> dict:
    cfg, sc = _W["cfg"], _W["scenario"]
    try:
        if _W.get("runner_exe"):
            from .sil import fly_process
            r = fly_process(cfg, sc, method, t_f, seed=seed, replan_hz=replan_hz,
                            exe=_W["runner_exe"], lockstep=True, plan_latency=plan_latency)
        else:
            r = fly(cfg, sc, method, t_f, seed=seed, tracker=_W["tracker"], replan_hz=replan_hz,
                    plan_latency=plan_latency)
    except Exception as e:  # noqa: BLE001 - re-raised with the flight named
        raise ExperimentError(f"{method} t_f = {t_f} seed {seed} re-plan {replan_hz:g} Hz: "
                              f"{e}") from None
    out = {"method": method, "t_f": t_f, "seed": seed, "replan_hz": replan_hz, "s_nom": r.s_nom,
           **r.metrics, "plan_time_s": r.plan_info["solve_time_s"], "flight_wall_s": r.wall_s,
           "status_counts": r.status_counts}
    if keep_series:
        out["series"] = {"t": r.t, "pixel_error": r.pixel_error(cfg), "position": r.x_true[:, :3],
                         "target_world": r.target_world, "x_goal": r.x_goal,
                         "target_path": r.target_path, "plan": r.plan,
                         "target_detected": r.target_detected}
    return out


class Progress:
    """A plain-text progress bar on stderr (redrawn in place on a terminal)."""

    def __init__(self, total: int, stream=None, width: int = 30, enabled: bool = True):
        self.total, self.done, self.width = total, 0, width
        self.stream = stream or sys.stderr
        self.enabled = enabled
        self.tty = hasattr(self.stream, "isatty") and self.stream.isatty()
        self.t0 = time.perf_counter()
        self._last_decile = -1

    def update(self, n: int = 1, note: str = "") -> None:
        self.done += n
        if not self.enabled:
            return
        el = time.perf_counter() - self.t0
        eta = el / self.done * (self.total - self.done) if self.done else 0.0
        fill = int(self.width * self.done / self.total)
        line = (f"[{'#' * fill}{'.' * (self.width - fill)}] {self.done}/{self.total} flights "
                f"{el:5.1f} s elapsed, ~{eta:4.0f} s left {note}")
        if self.tty:
            self.stream.write("\r" + line.ljust(100))
            if self.done == self.total:
                self.stream.write("\n")
        else:
            decile = 10 * self.done // self.total
            if decile != self._last_decile:
                self._last_decile = decile
                self.stream.write(line + "\n")
        self.stream.flush()


def default_jobs() -> int:
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:
        return max(1, os.cpu_count() or 1)


def run_experiment(cfg: Config, scenario, t_f_values=None, trials: int | None = None,
                   jobs: int | None = None, seed: int = 0, lib=None, methods=METHODS,
                   progress: bool = True, series_t_f=None, replan_values=(0.0,),
                   scheduler=None, retries: int = 1, worker_lib: str = "ship",
                   plan_latency=None, runner: str = "inprocess") -> dict:
    """Fly every (method, t_f, trial) and aggregate; see the module docstring for the dict.

    ``series_t_f``: the t_f values whose first trial keeps its time series for the figures
    (default: all).  ``replan_values``: re-plan rates in Hz (0 = plan once, the paper),
    each flown with the same seeds.  ``scheduler``: fly on a Dask cluster instead of the
    local process pool (:mod:`tavn_gen.cluster`; ``retries``, ``worker_lib`` there).
    ``plan_latency``: the flights' planning latency model (:func:`tavn_gen.flight.fly`;
    default one control period).  ``runner``: ``"inprocess"`` (the core through ctypes)
    or ``"process"`` (every flight through tavn_runner over loopback MAVLink in lockstep,
    :mod:`tavn_gen.sil`; local only, not with ``scheduler``).
    """
    hz_values = tuple(dict.fromkeys(check_replan_hz(h) for h in replan_values))
    check_plan_latency(plan_latency, cfg.observer.dt)
    if not hz_values:
        raise ValueError("replan_values: expected at least one rate (0 = plan once)")
    t_fs = tuple(check_tf(t, f"t_f_values[{i}]") for i, t in
                 enumerate(scenario.t_f_values if t_f_values is None else t_f_values))
    trials = int(scenario.trials if trials is None else trials)
    if trials < 1:
        raise ValueError(f"trials = {trials}: must be >= 1")
    jobs = default_jobs() if jobs is None else int(jobs)
    if jobs < 1:
        raise ValueError(f"jobs = {jobs}: must be >= 1")
    for m in methods:
        if m not in METHODS:
            raise ValueError(f"method {m!r}: allowed {', '.join(METHODS)}")
    if runner not in ("inprocess", "process"):
        raise ValueError(f"runner = {runner!r}: allowed inprocess, process")
    if runner == "process" and scheduler is not None:
        raise ValueError("runner = 'process' flies through a local tavn_runner: not with a "
                         "Dask scheduler (use runner = 'inprocess' on a cluster)")
    so = str(library_path(cfg, lib))                  # build once, before the workers start
    load_controllers(cfg, so)                         # and fail here, not in every worker
    exe = None
    if runner == "process":
        from .sil import plan_ticks_for, runner_for
        plan_ticks_for(plan_latency, cfg.observer.dt)
        exe = str(runner_for(cfg))
    keep = set(t_fs if series_t_f is None else (float(t) for t in series_t_f))
    tasks = [(m, tf, seed + i, i == 0 and tf in keep, hz, plan_latency)
             for hz in hz_values for tf in t_fs for i in range(trials) for m in methods]
    bar = Progress(len(tasks), enabled=progress)
    t0 = time.perf_counter()
    flights = []
    if scheduler is not None:
        from .cluster import run_experiment_tasks
        flights, jobs = run_experiment_tasks(scheduler, cfg, scenario, so, tasks, bar,
                                             retries=retries, worker_lib=worker_lib)
    elif jobs == 1:
        _init_worker(cfg, scenario, so, exe)
        for task in tasks:
            flights.append(_fly_one(*task))
            bar.update(note=f"({task[0]} t_f {task[1]:g}{_hz_note(task[4])})")
    else:
        with ProcessPoolExecutor(max_workers=min(jobs, len(tasks)), initializer=_init_worker,
                                 initargs=(cfg, scenario, so, exe)) as pool:
            futs = [pool.submit(_fly_one, *task) for task in tasks]
            try:
                for f in as_completed(futs):
                    r = f.result()
                    flights.append(r)
                    bar.update(note=f"({r['method']} t_f {r['t_f']:g}{_hz_note(r['replan_hz'])})")
            except BaseException:
                for f in futs:
                    f.cancel()
                raise
    wall = time.perf_counter() - t0
    res = aggregate(cfg, scenario, flights, t_fs, methods, trials, jobs, seed, so, wall,
                    hz_values)
    res["plan_latency"] = ("one control period" if plan_latency is None else plan_latency)
    res["runner"] = runner
    return res


def _hz_note(hz: float) -> str:
    return f", re-plan {hz:g} Hz" if hz > 0 else ""


REPLAN_FIELDS = ("n_replans", "replan_failed", "replan_not_visible", "replan_solve_ms_median",
                 "replan_solve_ms_max")


def aggregate(cfg, scenario, flights, t_fs, methods, trials, jobs, seed, lib, wall,
              hz_values=(0.0,)) -> dict:
    """Means over trials per (method, t_f, re-plan rate), with the per-trial values and the
    paper's figures.  Time series: key (method, t_f) for plan-once flights,
    (method, t_f, replan_hz) for re-planning ones."""
    fields = RESULT_FIELDS + EXTRA_FIELDS + ("qp_iter_max", "plan_time_s", "flight_wall_s") \
        + REPLAN_FIELDS
    runs, series = [], {}
    for hz in hz_values:
        for tf in t_fs:
            for m in methods:
                per = sorted((f for f in flights if f["method"] == m and f["t_f"] == tf
                              and f.get("replan_hz", 0.0) == hz), key=lambda f: f["seed"])
                for f in per:
                    if "series" in f:
                        series[(m, tf) if hz == 0 else (m, tf, hz)] = f.pop("series")
                mean = mean_over_trials(per, fields)
                runs.append({"method": m, "t_f": tf, "replan_hz": hz, "s_nom": per[0]["s_nom"],
                             "trials": len(per), **mean,
                             "per_trial": [{"seed": f["seed"], **{k: f[k] for k in fields},
                                            "status_counts": f["status_counts"]} for f in per]})
    from .metrics import __doc__ as definitions
    return {"scenario": scenario.name, "scenario_hash": scenario.hash(), "config": cfg.name,
            "config_hash": cfg.hash(), "library": str(lib), "seed": seed, "trials": trials,
            "jobs": jobs, "wall_s": wall, "replan_values": list(hz_values),
            "moving_target": bool(getattr(scenario, "moving", False)),
            "definitions": definitions.strip(),
            "runs": runs, "paper": {str(k): v for k, v in PAPER.items()}, "_series": series}


def write_results(results: dict, out_dir: str | Path) -> Path:
    """Write ``results.json`` (without the in-memory time series) into ``out_dir``."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    path = out / "results.json"
    d = {k: v for k, v in results.items() if not k.startswith("_")}
    path.write_text(json.dumps(json_safe(d), indent=1, allow_nan=False) + "\n")
    return path


def run_of(results: dict, method: str, t_f: float, replan_hz: float = 0.0) -> dict:
    """The run of (method, t_f) planned once (or re-planned at ``replan_hz``)."""
    for r in results["runs"]:
        if r["method"] == method and abs(r["t_f"] - t_f) < 1e-9 \
                and abs(r.get("replan_hz", 0.0) - replan_hz) < 1e-9:
            return r
    raise KeyError(f"no run for {method} t_f = {t_f}" + _hz_note(replan_hz))
