"""``tavn-gen plan``: compute an OVS (or PBVS) trajectory for a scenario and write it as JSON.

The OVS solver is chosen in one place, :func:`solve_plan`: the generated C planner by
default (the default generated library, built/loaded like ``tavn-gen fly`` does), IPOPT on
the same NLP with ``--solver ipopt``, and IPOPT as the fallback, with a note in the plan's
``solver.note``, when no compiler or library is available or the C solve fails.
"""
from __future__ import annotations

import json
import math
import sys
from pathlib import Path

import numpy as np

from ..config import ConfigError, load_config
from ..pbvs import interpolate
from ..planner import PlanResult, pixel_errors, solve_ovs_any
from ..scenario import load_scenario

from .args import TF_MAX, TF_MIN, add_config_argument, check_out_file, check_seed, check_tf


def add_arguments(p) -> None:
    p.add_argument("--tf", type=float, required=True, metavar="S",
                   help=f"final time t_f in seconds, in [{TF_MIN:g}, {TF_MAX:g}]")
    p.add_argument("--scenario", default="paper-sim", metavar="NAME|FILE",
                   help="scenario YAML or built-in name (default: paper-sim)")
    p.add_argument("--method", choices=("ovs", "pbvs"), default="ovs",
                   help="ovs: the optimal planner (eq. 4); pbvs: linear interpolation")
    add_config_argument(p)
    p.add_argument("--seed", type=int, default=None, metavar="S",
                   help="perturb the detected goal with the scenario's detection noise "
                        "(default: the noise-free goal)")
    p.add_argument("--solver", choices=("c", "ipopt"), default="c",
                   help="OVS solver: c, the generated C planner (default; IPOPT when it is "
                        "unavailable), or ipopt")
    p.add_argument("--out", required=True, metavar="plan.json", help="output JSON file")
    p.add_argument("--plot", default=None, metavar="plan.png", help="also write a figure")


_PLANNERS: dict = {}


def c_planner(cfg):
    """The generated C planner for ``cfg`` (library built if needed, as for a flight)."""
    key = cfg.hash()
    if key not in _PLANNERS:
        from ..binding import Library, Planner
        from ..flight import library_path
        _PLANNERS[key] = Planner(Library(library_path(cfg)))
    return _PLANNERS[key]


def solve_plan(cfg, x0, x_goal, target_world, t_f, solver: str = "c"
               ) -> tuple[PlanResult, str]:
    """(result, note): the OVS solver used by the command (the one place that picks it).

    ``solver`` "c": the generated C planner, cold started; when the library cannot be
    built or loaded (no compiler), or the C solve fails, IPOPT on the same NLP, and
    ``note`` says why.  ``solver`` "ipopt": IPOPT alone.
    """
    if solver not in ("c", "ipopt"):
        raise ConfigError(f"solver {solver!r}: allowed 'c' or 'ipopt'")
    planner, note = None, ""
    if solver == "c":
        try:
            planner = c_planner(cfg)
        except (OSError, RuntimeError) as e:
            first = (str(e).strip().splitlines() or [type(e).__name__])[0]
            note = f"C planner unavailable ({first}); solved with IPOPT"
    r, why = solve_ovs_any(cfg, x0, x_goal, target_world, t_f, planner)
    return r, note or why


def _list(a):
    return np.asarray(a, float).tolist()


def build_document(cfg, scen, method: str, t_f: float, seed=None, solver: str = "c"):
    """(document dict, ok flag) of one plan; see ``tavn-gen plan --help``."""
    rng = None if seed is None else np.random.default_rng(seed)
    x_goal, P = scen.goal(cfg, rng)
    x0 = scen.x0
    N = cfg.planner.N
    pbvs = interpolate(x0, x_goal, t_f, N, g=cfg.model.g)
    ok = True
    baseline = None
    if method == "ovs":
        r, note = solve_plan(cfg, x0, x_goal, P, t_f, solver)
        ok = r.success
        traj = r.trajectory if r.success else r.fallback
        solver = {"name": r.solver, "status": r.status, "success": r.success,
                  "iterations": r.iterations, "solve_time_s": r.solve_time_s,
                  "objective": r.objective, "cost_terms": r.cost_terms,
                  "constraint_violation": r.constraint_violation, "kkt": r.kkt,
                  "fallback_used": not r.success}
        if note:
            solver["note"] = note
        be = pixel_errors(cfg, pbvs, P)
        bn = np.linalg.norm(be, axis=1)
        baseline = {"method": "pbvs", "x": _list(pbvs.x), "pixel_error": _list(be),
                    "avg_px": float(bn.mean()), "max_px": float(bn.max())}
        x_goal_used = r.x_goal
    else:
        traj = pbvs
        solver = {"name": "interpolation", "status": "ok", "success": True, "iterations": 0,
                  "solve_time_s": 0.0, "objective": None, "fallback_used": False}
        x_goal_used = pbvs.x[-1]
    e = pixel_errors(cfg, traj, P)
    n = np.linalg.norm(e, axis=1)
    u = traj.u
    doc = {
        "format": "tavn-gen plan 1",
        "method": method if ok else "pbvs-fallback",
        "problem": {
            "config_hash": cfg.hash(), "config_source": cfg.source,
            "scenario": scen.name, "scenario_hash": scen.hash(), "scenario_source": scen.source,
            "seed": seed, "x0": _list(x0), "goal": _list(x_goal_used), "target": _list(P),
            "t_f": t_f, "N": N, "s_nom": scen.nominal_speed(x_goal, t_f),
            "rk4_substeps": cfg.planner.rk4_substeps,
            "weights": {"Q": list(cfg.planner.Q), "R": list(cfg.planner.R),
                        "H": _list(cfg.H.diagonal()), "u_ref": list(cfg.planner.u_ref),
                        "pixel_target": list(cfg.planner.pixel_target)},
            "u_min": _list(cfg.u_min), "u_max": _list(cfg.u_max),
        },
        "solver": solver,
        "t": _list(traj.t), "x": _list(traj.x), "u": _list(u),
        "pixel_error": _list(e), "pixel_error_norm": _list(n),
        "summary": {"avg_px": float(n.mean()), "max_px": float(n.max()),
                    "rms_thrust": float(np.sqrt(np.mean(u[:, 3] ** 2))),
                    "rms_roll_cmd_deg": float(np.degrees(np.sqrt(np.mean(u[:, 0] ** 2)))),
                    "rms_pitch_cmd_deg": float(np.degrees(np.sqrt(np.mean(u[:, 1] ** 2)))),
                    "rms_yaw_rate_cmd": float(np.sqrt(np.mean(u[:, 2] ** 2)))},
    }
    if baseline is not None:
        doc["baseline"] = baseline
    return doc, ok


def run(args) -> int:
    tf = check_tf("--tf", args.tf)
    check_seed(args.seed)
    out = check_out_file("--out", args.out)
    if args.plot is not None:
        check_out_file("--plot", args.plot)
    cfg = load_config(args.config)
    scen = load_scenario(args.scenario)
    from ..feasibility import check_min_tf
    check_min_tf(cfg, scen.x0, scen.goal(cfg, None)[0], float(tf), "--tf")   # exit 2 below it
    doc, ok = build_document(cfg, scen, args.method, float(tf), args.seed, args.solver)
    out.write_text(json.dumps(doc, indent=1) + "\n")
    if args.plot is not None:
        from ..plots import plot_plan
        plot_plan(doc, args.plot)
    s, sv = doc["summary"], doc["solver"]
    if sv.get("note"):
        print(f"tavn-gen plan: note: {sv['note']}", file=sys.stderr)
    print(f"{doc['method']} t_f={tf:g}s: {sv['name']} {sv['status']} "
          f"({sv['iterations']} it, {sv['solve_time_s'] * 1e3:.0f} ms); pixel error avg "
          f"{s['avg_px']:.1f} px, max {s['max_px']:.1f} px -> {out}")
    if not ok:
        print(f"tavn-gen plan: warning: {sv['name']} failed ({sv['status']}); wrote the PBVS "
              "interpolation instead", file=sys.stderr)
        return 1
    return 0
