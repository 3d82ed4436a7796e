"""``tavn-gen bench planner``: the generated C OVS planner against IPOPT on the same NLP.

The planner is built (for ``--N`` if it differs from the config) into a temp dir.  The
problems are the paper-sim start with noisy goals (``load_scenario("paper-sim").goal``)
at t_f ∈ {10.2, 7.5, 6.6, 5.1} s.  Each C solve is timed with ``time.perf_counter_ns``
around the ctypes call alone (``Planner.last_solve_ns``; the call overhead is ~1 µs
against milliseconds).  *Cold*: reset, start from the minimum-jerk cold start.  *Warm*: right
after a cold solve, the goal perturbed by ~5 cm / 1°, started from that solution.  The
peer is IPOPT (MUMPS, the options of ``tavn_gen.planner``) on the identical NLP
(``build_nlp(...).solve`` timed alone, NLP build excluded), from the same start as the
cold C solve (:func:`tavn_gen.initial_guess.minimum_jerk`).
"""
from __future__ import annotations

import dataclasses
import sys
import tempfile
from pathlib import Path

import numpy as np

from . import codegen
from .binding import Planner
from .config import load_config
from .initial_guess import minimum_jerk
from .planner import build_nlp
from .rotations import unwrap_near
from .scenario import load_scenario

T_F = (10.2, 7.5, 6.6, 5.1)


def _progress(msg: str):
    print(f"  ... {msg}", file=sys.stderr, flush=True)


def _stats(v):
    v = np.asarray(v, float)
    return float(np.median(v)), float(np.percentile(v, 95)), float(v.max())


def _ipopt(nlp, cfg, x0, xg, P, t_f):
    xg = xg.copy()
    xg[5] = unwrap_near(xg[5], x0[5])
    pb = minimum_jerk(x0, xg, t_f, nlp.N, g=cfg.model.g, u_min=cfg.u_min, u_max=cfg.u_max)
    p = nlp.params(xg, P, t_f / nlp.N, np.zeros(3))
    lbx, ubx = nlp.bounds(x0, xg)
    w0 = np.clip(nlp.pack_w(pb.x, pb.u), lbx, ubx)
    _, f, stats, dt = nlp.solve(w0, p, lbx, ubx)
    return f, bool(stats.get("success")), int(stats.get("iter_count", -1)), dt


def run(args) -> int:
    cfg = load_config(args.config)
    if args.N is not None and args.N != cfg.planner.N:
        cfg = dataclasses.replace(cfg, planner=dataclasses.replace(cfg.planner, N=int(args.N)))
    per_tf = max(1, -(-int(getattr(args, "solves", 52) or 52) // len(T_F)))
    sc = load_scenario("paper-sim")
    rng = np.random.default_rng(2026)
    rec = {"cold": [], "warm": [], "ipopt": []}
    it = {"cold": [], "warm": [], "ipopt": []}
    fails = {"cold": 0, "warm": 0, "ipopt": 0}
    rel = []
    with tempfile.TemporaryDirectory() as d:
        folder = Path(d)
        _progress(f"building the planner (N = {cfg.planner.N})")
        codegen.generate(cfg, folder)
        codegen.compile_library(folder)
        pl = Planner(folder)
        _progress("building the IPOPT NLP (not timed)")
        nlp = build_nlp(cfg)
        _progress(f"{per_tf * len(T_F)} cold + warm C solves and IPOPT solves")
        for t_f in T_F:
            for _ in range(per_tf):
                xg, P = sc.goal(cfg, rng)
                pl.reset()
                s = pl.solve(sc.x0, xg, P, t_f)
                rec["cold"].append(pl.last_solve_ns * 1e-6)
                it["cold"].append(s.iterations)
                fails["cold"] += not s.success
                f_ip, ok, n_ip, dt = _ipopt(nlp, cfg, sc.x0, xg, P, t_f)
                rec["ipopt"].append(dt * 1e3)
                it["ipopt"].append(n_ip)
                fails["ipopt"] += not ok
                if ok and s.success:
                    rel.append(abs(s.objective - f_ip) / abs(f_ip))
                xg2 = xg.copy()
                xg2[[0, 1, 2]] += rng.normal(0.0, 0.05, 3)
                xg2[5] += rng.normal(0.0, 0.02)
                s2 = pl.solve(sc.x0, xg2, P, t_f)
                rec["warm"].append(pl.last_solve_ns * 1e-6)
                it["warm"].append(s2.iterations)
                fails["warm"] += not s2.success
    n = len(rec["cold"])
    print(f"tavn-gen bench planner: N = {cfg.planner.N}, RK4 substeps {cfg.planner.rk4_substeps}, "
          f"{n} problems (paper-sim, noisy goals, t_f in {list(T_F)} s)")
    print("C timed with perf_counter_ns around the ctypes call; IPOPT: PlannerNLP.solve alone")
    print(f"{'':22s}{'median ms':>11s}{'p95 ms':>9s}{'max ms':>9s}{'iter med':>10s}{'iter max':>10s}"
          f"{'failed':>8s}")
    for name, label in (("cold", "C planner, cold"), ("warm", "C planner, warm"),
                        ("ipopt", "IPOPT (MUMPS)")):
        m, p95, mx = _stats(rec[name])
        print(f"{label:22s}{m:11.2f}{p95:9.2f}{mx:9.2f}{np.median(it[name]):10.0f}"
              f"{max(it[name]):10d}{fails[name]:8d}")
    ip = _stats(rec["ipopt"])[0]
    print(f"ratio IPOPT / C (median): cold {ip / _stats(rec['cold'])[0]:.0f}x, "
          f"warm {ip / _stats(rec['warm'])[0]:.0f}x")
    if rel:
        print(f"same NLP: |f_C - f_IPOPT| / f_IPOPT max {max(rel):.1e} over {len(rel)} cold solves")
    print(f"sizeof({cfg.prefix}_planner) = {pl.sizeof} bytes")
    return 0 if fails["cold"] == 0 and fails["warm"] == 0 else 1
