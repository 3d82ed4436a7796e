"""Parameter sweeps: experiment flights over a grid of scenario and config values, one
tidy CSV row per flight (``sweep.csv``) and a summary figure (``sweep.png``).

A grid axis is ``KEY=VALUES`` with VALUES a YAML list, e.g. ::

    t_f=[5.1, 7.5]                       # the flight's final time (default: the scenario's)
    method=[ovs]                         # default: ovs and pbvs
    replan_hz=[0, 2]                     # online re-planning rate (default: 0, plan once)
    wind.mean=[[0,0,0],[2,0,0]]          # a scenario value (or scenario.wind.mean)
    wind.gust_std=[0, 1]
    tracker.Q.0=[40, 80]                 # a config value (or config.tracker.Q.0): item 0
    scenario=[paper-sim, windy]          # whole scenarios (built-in names or YAML files)
    config=[neo, quad]                   # whole configs

A key names a scenario field first, then a config field; ``scenario.`` / ``config.`` make
it explicit, a numeric part indexes a list; ``scenario`` / ``config`` alone swap the
base scenario / config (the other keys are then set on it).  Every value is validated by the scenario or
config loader (:class:`~tavn_gen.config.ConfigError` names the axis).  The grid is the
product of the axes; every point is flown ``trials`` times with seeds seed + i, each
flight with the experiment's per-flight function, so a point flies exactly the flights
``tavn-gen experiment`` flies for its scenario and config.  Locally the flights run in a
process pool (``jobs``); with ``scheduler`` on a Dask cluster (:mod:`tavn_gen.cluster`).

Per flight, beside the experiment's metrics: ``plan_avg_px`` / ``plan_max_px`` (the
reference flown, sampled at the control ticks of [0, t_f], seen against the target the
planner was given: what the plan promised) and ``hover_avg_px`` / ``hover_max_px`` /
``hover_final_px`` (the true pixel error over the hover after t_f, and at the last tick).
A failed flight is a row with ``status`` = ``failed`` and its ``error``.
"""
from __future__ import annotations

import copy
import csv
import itertools
import json
import math
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import yaml

from .config import Config, ConfigError, check_tf
from .config import from_dict as config_from_dict
from .flight import METHODS, check_replan_hz, library_path
from .metrics import EXTRA_FIELDS, RESULT_FIELDS, target_pixels
from .scenario import from_dict as scenario_from_dict

FLIGHT_KEYS = ("t_f", "method", "replan_hz")
BASE_KEYS = ("scenario", "config")
DERIVED_FIELDS = ("plan_avg_px", "plan_max_px", "hover_avg_px", "hover_max_px",
                  "hover_final_px")
METRIC_FIELDS = RESULT_FIELDS + EXTRA_FIELDS + ("qp_iter_max", "plan_time_s",
                                                "flight_wall_s") + DERIVED_FIELDS
MAX_FLIGHTS = 100000


@dataclass(frozen=True)
class Axis:
    """One grid axis: a key (``t_f``, ``method``, ``replan_hz``, ``scenario.<path>`` or
    ``config.<path>``) and its values."""
    key: str
    values: tuple

    @property
    def name(self) -> str:
        """The CSV column: the key without its ``scenario.`` / ``config.`` prefix."""
        return _column(self.key)


def _column(key: str) -> str:
    head, _, rest = key.partition(".")
    return rest if head in BASE_KEYS and rest else key


def _fields(obj) -> set:
    return set(obj.to_dict())


def parse_axis(text: str, cfg: Config, scenario) -> Axis:
    """``KEY=VALUES`` (VALUES a YAML list) → an :class:`Axis` with the key made explicit."""
    if "=" not in text:
        raise ConfigError(f"grid axis {text!r}: expected KEY=[v1, v2, ...]")
    key, raw = (s.strip() for s in text.split("=", 1))
    try:
        vals = yaml.safe_load(raw)
    except yaml.YAMLError:
        raise ConfigError(f"grid axis {key}: {raw!r} is not a YAML list") from None
    if not isinstance(vals, list) or not vals:
        raise ConfigError(f"grid axis {key}: expected a non-empty YAML list, got {raw!r}")
    head = key.split(".")[0]
    if key in FLIGHT_KEYS:
        full = key
        if key == "method":
            for m in vals:
                if m not in METHODS:
                    raise ConfigError(f"grid axis method: {m!r} is not one of "
                                      f"{', '.join(METHODS)}")
        elif key == "replan_hz":
            vals = [check_replan_hz(v) for v in vals]
        else:
            vals = [check_tf(v, "grid axis t_f") for v in vals]
    elif key in BASE_KEYS:
        from .config import load_config
        from .scenario import load_scenario
        full = key
        for v in vals:
            if not isinstance(v, str):
                raise ConfigError(f"grid axis {key}: {v!r} is not a {key} name or file")
            (load_scenario if key == "scenario" else load_config)(v)   # ConfigError if bad
    elif head in BASE_KEYS:
        full = key
    elif head in _fields(scenario):
        full = f"scenario.{key}"
    elif head in _fields(cfg):
        full = f"config.{key}"
    else:
        raise ConfigError(f"grid axis {key}: unknown key (allowed: {', '.join(FLIGHT_KEYS)}, "
                          f"a scenario field ({', '.join(sorted(_fields(scenario)))}) or a "
                          f"config field ({', '.join(sorted(_fields(cfg)))}))")
    if len(set(json.dumps(v, sort_keys=True) for v in vals)) != len(vals):
        raise ConfigError(f"grid axis {key}: repeated values in {raw}")
    return Axis(full, tuple(vals))


def _set_path(d: dict, path: list, value, what: str) -> None:
    cur = d
    for i, part in enumerate(path):
        last = i == len(path) - 1
        if isinstance(cur, list):
            if not part.isdigit() or int(part) >= len(cur):
                raise ConfigError(f"grid axis {what}: {part!r} is not an index of a list of "
                                  f"{len(cur)}")
            part = int(part)
        elif not isinstance(cur, dict) or part not in cur:
            if isinstance(cur, dict) and last:     # an optional field not in the resolved dict
                cur[part] = value
                return
            raise ConfigError(f"grid axis {what}: no field {part!r}")
        if last:
            cur[part] = value
        else:
            cur = cur[part]


def point_setup(cfg: Config, scenario, point: dict) -> tuple[Config, object]:
    """The (config, scenario) of a grid point: the base ones with the point's values set,
    validated again (ConfigError naming the axis)."""
    from .config import load_config
    from .scenario import load_scenario
    if "config" in point:
        cfg = load_config(point["config"])
    if "scenario" in point:
        scenario = load_scenario(point["scenario"])
    cd, sd = None, None
    for key, value in point.items():
        if key in FLIGHT_KEYS or key in BASE_KEYS:
            continue
        kind, path = key.split(".", 1)
        if kind == "config":
            cd = json.loads(json.dumps(cfg.to_dict())) if cd is None else cd
            _set_path(cd, path.split("."), copy.deepcopy(value), key)
        else:
            sd = _scenario_dict(scenario) if sd is None else sd
            _set_path(sd, path.split("."), copy.deepcopy(value), key)
    try:
        c = cfg if cd is None else config_from_dict(cd, source=f"{cfg.source} + sweep")
        s = scenario if sd is None else scenario_from_dict(sd, source=f"{scenario.source} + sweep")
    except ConfigError as e:
        raise ConfigError(f"grid point {_point_text(point)}: {e}") from None
    return c, s


def _scenario_dict(scenario) -> dict:
    return json.loads(json.dumps(scenario.to_dict()))     # tuples → lists all the way down


def _point_text(point: dict) -> str:
    return ", ".join(f"{k}={json.dumps(v)}" for k, v in point.items())


def grid(axes: list[Axis]) -> list[dict]:
    """The product of the axes: one {key: value} per point, in axis order."""
    keys = [a.key for a in axes]
    if len(set(keys)) != len(keys):
        raise ConfigError(f"grid: an axis is given twice ({', '.join(keys)})")
    return [dict(zip(keys, combo)) for combo in itertools.product(*(a.values for a in axes))]


@dataclass
class SweepFlight:
    point: int
    values: dict
    cfg: Config
    scenario: object
    lib: str
    task: tuple           # the experiment task (method, t_f, seed, keep_series, replan_hz)


def plan_flights(cfg: Config, scenario, axes: list[Axis], trials: int = 1, seed: int = 0,
                 lib=None) -> list[SweepFlight]:
    """Every flight of the sweep, with the library of its config built (once per config);
    ``lib``: the compiled library of the base config (others: :func:`library_path`)."""
    if isinstance(trials, bool) or not isinstance(trials, int) or not 1 <= trials <= 10000:
        raise ConfigError(f"trials = {trials!r} is out of range; allowed [1, 10000]")
    points = grid(axes)
    out, libs = [], {}
    for ip, point in enumerate(points):
        c, s = point_setup(cfg, scenario, point)
        if c.codegen_hash() not in libs:
            libs[c.codegen_hash()] = str(library_path(c, lib if c.codegen_hash() == cfg.codegen_hash() else None))
        t_fs = [point["t_f"]] if "t_f" in point else list(s.t_f_values)
        methods = [point["method"]] if "method" in point else list(METHODS)
        hz = point.get("replan_hz", 0.0)
        for tf in t_fs:
            for i in range(trials):
                for m in methods:
                    out.append(SweepFlight(ip, point, c, s, libs[c.codegen_hash()],
                                           (m, float(tf), seed + i, True, hz)))
        if len(out) > MAX_FLIGHTS:
            raise ConfigError(f"sweep: more than {MAX_FLIGHTS} flights; reduce the grid")
    return out


def flight_row(f: SweepFlight, result: dict | None, error: str | None) -> dict:
    """One tidy row: the point's values, the flight, its metrics and derived pixel errors."""
    m, tf, seed, _, hz = f.task
    row = {"point": f.point}
    for k, v in f.values.items():
        if k not in FLIGHT_KEYS:
            row[_column(k)] = v if isinstance(v, (int, float, str)) else json.dumps(v)
    row.update(method=m, t_f=tf, seed=seed, replan_hz=hz, config_hash=f.cfg.hash()[:12],
               scenario_hash=f.scenario.hash()[:12],
               status="ok" if error is None else "failed", error=error or "")
    if result is None:
        row.update({k: math.nan for k in ("s_nom",) + METRIC_FIELDS})
        return row
    row["s_nom"] = result["s_nom"]
    for k in RESULT_FIELDS + EXTRA_FIELDS + ("qp_iter_max", "plan_time_s", "flight_wall_s"):
        row[k] = result.get(k, math.nan)
    row.update(derived_pixel_errors(f.cfg, f.scenario, tf, result["series"]))
    return row


def derived_pixel_errors(cfg: Config, scenario, t_f: float, series: dict) -> dict:
    """plan_avg_px / plan_max_px and hover_* (module docstring) from a flight's series."""
    from .camera import Camera
    t = np.asarray(series["t"], float)
    e = np.linalg.norm(np.asarray(series["pixel_error"], float), axis=1)
    win = t <= t_f + 1e-9
    hover = ~win
    out = {"hover_avg_px": float(np.nanmean(e[hover])) if hover.any() else math.nan,
           "hover_max_px": float(np.nanmax(e[hover])) if hover.any() else math.nan,
           "hover_final_px": float(e[-1])}
    plan = series.get("plan")
    if plan is None:
        out["plan_avg_px"] = out["plan_max_px"] = math.nan
        return out
    x_plan, _ = plan.sample(t[win])
    pix, front, _ = target_pixels(cfg, x_plan, np.asarray(series["target_detected"], float))
    pi = Camera.from_config(cfg).pixel_of_view(scenario.desired_view)
    ep = np.linalg.norm(pix[front] - pi, axis=1)
    out["plan_avg_px"] = float(ep.mean()) if ep.size else math.nan
    out["plan_max_px"] = float(ep.max()) if ep.size else math.nan
    return out


def run_sweep(cfg: Config, scenario, axes: list[Axis], trials: int = 1, seed: int = 0,
              jobs: int | None = None, scheduler=None, retries: int = 1,
              worker_lib: str = "ship", progress: bool = True, lib=None) -> dict:
    """Fly the sweep; returns {"rows": [...], "axes", "flights", "failed", "workers",
    "wall_s"}, rows in flight order (point, t_f, trial, method)."""
    from .experiment import Progress, default_jobs
    flights = plan_flights(cfg, scenario, axes, trials, seed, lib)
    bar = Progress(len(flights), enabled=progress)
    t0 = time.perf_counter()
    results: dict = {}
    errors: dict = {}

    def note(f, _r=None):
        return f"(point {f.point}, {f.task[0]} t_f {f.task[1]:g})"

    if scheduler is not None:
        from .cluster import FlightJob, LibraryBundle, connect, n_workers, run_flights
        bundles: dict = {}
        jobs_ = []
        for f in flights:
            if worker_lib == "ship":
                lib = bundles.setdefault(f.lib, LibraryBundle.from_folder(f.lib))
            elif worker_lib == "build":
                lib = None
            else:
                raise ConfigError(f"worker_lib = {worker_lib!r}: allowed ship, build")
            jobs_.append(FlightJob(f.cfg, f.scenario, lib, f.task))
        with connect(scheduler) as client:
            workers = n_workers(client)
            pos = {id(j): i for i, j in enumerate(jobs_)}
            results, errors = run_flights(client, jobs_, bar, retries,
                                          note=lambda j, r: note(flights[pos[id(j)]]))
    else:
        from .cluster import run_flight
        workers = default_jobs() if jobs is None else int(jobs)
        if workers < 1:
            raise ConfigError(f"jobs = {jobs}: must be >= 1")
        if workers == 1:
            for i, f in enumerate(flights):
                try:
                    results[i] = run_flight(f.cfg, f.scenario, f.lib, f.task)
                except Exception as e:  # noqa: BLE001 - reported in the flight's row
                    errors[i] = f"{type(e).__name__}: {e}"
                bar.update(note=note(f))
        else:
            from concurrent.futures import ProcessPoolExecutor, as_completed
            with ProcessPoolExecutor(max_workers=min(workers, len(flights))) as pool:
                futs = {pool.submit(run_flight, f.cfg, f.scenario, f.lib, f.task): i
                        for i, f in enumerate(flights)}
                for fu in as_completed(futs):
                    i = futs[fu]
                    exc = fu.exception()
                    if exc is None:
                        results[i] = fu.result()
                    else:
                        errors[i] = f"{type(exc).__name__}: {exc}"
                    bar.update(note=note(flights[i]))
    rows = [flight_row(f, results.get(i), errors.get(i)) for i, f in enumerate(flights)]
    return {"rows": rows, "axes": axes, "flights": len(flights), "failed": len(errors),
            "workers": workers, "wall_s": time.perf_counter() - t0}


def write_csv(rows: list[dict], path) -> Path:
    """The tidy table: one row per flight, floats written exactly (repr), NaN as empty."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    cols = list(dict.fromkeys(k for r in rows for k in r))
    with open(path, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=cols, lineterminator="\n")
        w.writeheader()
        for r in rows:
            w.writerow({k: _cell(r.get(k, "")) for k in cols})
    return path


def _cell(v):
    if isinstance(v, (float, np.floating)):
        return "" if not math.isfinite(v) else repr(float(v))
    if isinstance(v, np.integer):
        return int(v)
    return v


def summary(rows: list[dict], axes: list[Axis]) -> list[dict]:
    """Means over trials per (point, method, t_f) of the headline fields."""
    groups: dict = {}
    for r in rows:
        groups.setdefault((r["point"], r["method"], r["t_f"], r["replan_hz"]), []).append(r)
    out = []
    for (p, m, tf, hz), rs in groups.items():
        ok = [r for r in rs if r["status"] == "ok"]
        d = {k: v for k, v in rs[0].items() if k in [a.name for a in axes]}
        d.update(point=p, method=m, t_f=tf, replan_hz=hz, flights=len(rs), failed=len(rs) - len(ok))
        for k in ("avg_px", "plan_avg_px", "max_px", "hover_avg_px", "hover_final_px",
                  "final_pos_err", "tracker_failures"):
            v = np.array([r[k] for r in ok], float)
            v = v[np.isfinite(v)]
            d[k] = float(v.mean()) if v.size else math.nan
        out.append(d)
    return out


def format_summary(rows: list[dict], axes: list[Axis]) -> str:
    """A plain-text table of :func:`summary`."""
    s = summary(rows, axes)
    names = [a.name for a in axes if a.key not in FLIGHT_KEYS]
    head = names + ["method", "t_f", "replan", "n", "fail", "plan px", "flown px", "max px",
                    "hover px", "final px", "pos err m", "trk fail"]
    lines = []
    for d in s:
        cells = [str(d.get(n, "")) for n in names] + [
            d["method"], f"{d['t_f']:g}", f"{d['replan_hz']:g}", str(d["flights"]),
            str(d["failed"])] + [_num(d[k]) for k in ("plan_avg_px", "avg_px", "max_px",
                                                      "hover_avg_px", "hover_final_px")] + [
            _num(d["final_pos_err"], 3), _num(d["tracker_failures"])]
        lines.append(cells)
    width = [max(len(h), *(len(c[i]) for c in lines)) for i, h in enumerate(head)]
    fmt = lambda cells: "  ".join(c.rjust(w) for c, w in zip(cells, width))  # noqa: E731
    return "\n".join([fmt(head), "-" * len(fmt(head))] + [fmt(c) for c in lines])


def _num(v, nd=1) -> str:
    return "—" if not (isinstance(v, (int, float)) and math.isfinite(v)) else f"{v:.{nd}f}"


def sweep_figure(rows: list[dict], axes: list[Axis], path) -> Path:
    """Flown (solid) and planned (dashed) average px, hover px and final position error
    against the first axis with more than one value, one line per combination of the
    other axes and the method (means over trials)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    s = summary(rows, axes)
    vary = [a for a in axes if len(a.values) > 1] or axes[:1]
    xa = vary[0] if vary else None
    xkey = xa.name if xa is not None else "t_f"
    xs_all = [d[xkey] if xkey in d else d.get(xkey) for d in s]
    labels = list(dict.fromkeys(str(v) for v in xs_all))
    numeric = all(isinstance(v, (int, float)) for v in xs_all)
    others = [a.name for a in axes if a.name != xkey]
    if "method" not in others:
        others.append("method")
    lines: dict = {}
    for d in s:
        lab = ", ".join(f"{k}={d[k]}" for k in others if k in d)
        lines.setdefault(lab, []).append(d)
    fig, axs = plt.subplots(1, 3, figsize=(15, 4.2))
    for i, (lab, ds) in enumerate(sorted(lines.items())):
        ds = sorted(ds, key=lambda d: d[xkey] if numeric else labels.index(str(d[xkey])))
        x = [d[xkey] if numeric else labels.index(str(d[xkey])) for d in ds]
        col = f"C{i % 10}"
        axs[0].plot(x, [d["avg_px"] for d in ds], "o-", color=col, label=f"{lab} flown")
        axs[0].plot(x, [d["plan_avg_px"] for d in ds], "s--", color=col, label=f"{lab} planned")
        axs[1].plot(x, [d["hover_avg_px"] for d in ds], "o-", color=col, label=lab)
        axs[2].plot(x, [d["final_pos_err"] for d in ds], "o-", color=col, label=lab)
    for ax, title in zip(axs, ("average pixel error over [0, t_f] (px)",
                               "hover pixel error after t_f (px)", "final position error (m)")):
        ax.set_title(title, fontsize=10)
        ax.set_xlabel(xkey)
        ax.grid(alpha=0.3)
        if not numeric:
            ax.set_xticks(range(len(labels)), labels, fontsize=8)
    axs[0].legend(fontsize=7)
    n = len(rows)
    fig.suptitle(f"sweep: {n} flights, means over trials", fontsize=11)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
