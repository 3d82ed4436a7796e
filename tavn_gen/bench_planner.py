"""``tavn-gen bench planner``: the generated C OVS planner against IPOPT on the same NLP.

The planner is built (for ``--N`` if it differs from the config) into a temp dir.  The
problems are the paper-sim start with noisy goals (``load_scenario("paper-sim").goal``)
at t_f ∈ {10.2, 7.5, 6.6, 5.1} s.  Each C solve is timed with ``time.perf_counter_ns``
around the ctypes call alone (``Planner.last_solve_ns``; the call overhead is ~1 µs
against milliseconds).  *Cold*: reset, start from the minimum-jerk cold start.  *Warm*:
right after a cold solve, the goal perturbed by ~5 cm / 1°, started from that solution.
The peer is IPOPT (MUMPS, the options of ``tavn_gen.planner``) on the identical NLP
(``build_nlp(...).solve`` timed alone, NLP build excluded), started twice: from the same
cold start as C (:func:`tavn_gen.initial_guess.minimum_jerk`) and from the PBVS poses;
the ratio uses the faster of the two on each problem, so it never flatters C.
``--repeat K`` times every solve (C cold, C warm, IPOPT from each start) K times and
keeps the fastest, against the noise of a shared machine.

``--random N`` adds N random problems (:func:`random_problem`: a target on a wall, an
off-axis goal view, a start 4-12 m behind it, 1.5-3.5 m/s on average; with
``--generator field`` :func:`field_problem`: starts from any side, the target possibly
behind the camera) solved cold by C and by IPOPT, and counts how often both converge to the same objective (0.1 %), C alone
fails, or C finds the lower of two different local minima, with C's cold median, p95,
p99 and max (with ``--repeat K`` each C solve the fastest of K; IPOPT once), in wall time
and in the thread's CPU time (``time.thread_time_ns``: what a loaded host does not inflate).

``--constraints 'z_min=8,z_max=15'`` benches the planner with those soft state
constraints (replacing the config's ``constraints:`` block; IPOPT solves the same NLP
with slacks); the QP iterations printed then count the interior point's iterations and
the exact solves of the rows' classification.
"""
from __future__ import annotations

import dataclasses
import sys
import tempfile
from pathlib import Path

import numpy as np

from . import codegen
from .binding import OK, PLANNER_CUT_SHORT, Planner
from .camera import Camera
from .config import PLANNER_TF_MAX, ConfigError, from_dict, load_config, read_yaml
from .goal import goal_pose, goal_state
from .initial_guess import minimum_jerk
from .pbvs import interpolate
from .planner import build_nlp, solve_ovs
from .rotations import unwrap_near
from .scenario import load_scenario

T_F = (10.2, 7.5, 6.6, 5.1)


def _progress(msg: str):
    print(f"  ... {msg}", file=sys.stderr, flush=True)


def _stats(v):
    v = np.asarray(v, float)
    return float(np.median(v)), float(np.percentile(v, 95)), float(v.max())


def parse_constraints(spec: str) -> dict:
    """``'z_min=8,z_max=15'`` -> ``{"z_min": 8.0, "z_max": 15.0}`` (``--constraints``); the
    keys and ranges are checked by the config's ``constraints:`` block."""
    out = {}
    for item in str(spec).split(","):
        key, eq, value = item.strip().partition("=")
        key = key.strip()
        if not eq or not key:
            raise ConfigError(f"--constraints: {item.strip()!r} is not KEY=VALUE (e.g. "
                              f"'z_min=8,z_max=15')")
        if key in out:
            raise ConfigError(f"--constraints: {key} given twice")
        try:
            out[key] = float(value)
        except ValueError:
            raise ConfigError(f"--constraints: {key} = {value.strip()!r} is not a number") from None
    return out


def bench_config(config, constraints=None):
    """The bench's config: ``config`` (file or built-in name) with its ``constraints:``
    block replaced by the parsed ``--constraints`` spec when one is given."""
    if constraints is None:
        return load_config(config)
    data, source = read_yaml("neo" if config is None else config, "tavn_gen.configs", "config")
    data = dict(data, constraints=parse_constraints(constraints))
    return from_dict(data, f"{source} + --constraints {constraints}")


def random_problem(cfg, rng):
    """(x0, x_goal, target, t_f): a target on a wall, a goal view of it off the optical
    axis (near the image edge), a start 4-12 m behind the goal, offset sideways and in
    height, flown at 1.5-3.5 m/s on average.  Redrawn by the caller when the target is
    not at least 1 m in front of the camera at the start."""
    cam = Camera.from_config(cfg)
    P = rng.uniform([-20, -20, 2], [20, 20, 12])
    facing = rng.uniform(-np.pi, np.pi)
    depth = rng.uniform(3.0, 6.0)
    d = np.array([rng.uniform(-0.3, 0.3) * depth, rng.uniform(-0.25, 0.25) * depth, depth])
    pg, yaw = goal_pose(cam, P, facing, d)
    xg = goal_state(pg, yaw)
    away = np.array([np.cos(facing), np.sin(facing), 0.0])
    side = np.array([-np.sin(facing), np.cos(facing), 0.0])
    p0 = pg + away * rng.uniform(4, 12) + side * rng.uniform(-6, 6) + [0, 0, rng.uniform(-3, 4)]
    yaw0 = np.arctan2(P[1] - p0[1], P[0] - p0[0]) + rng.uniform(-0.3, 0.3)
    x0 = np.array([*p0, 0, 0, yaw0, 0, 0, 0])
    t_f = np.abs(p0 - pg).sum() / rng.uniform(1.5, 3.5)
    return x0, xg, P, t_f


def field_problem(cfg, rng):
    """(x0, x_goal, target, t_f) unlike :func:`random_problem`: a target seen from any side
    at 2-9 m, with a goal view anywhere in the image, a start 3-25 m away in any direction
    (above or below the goal, down to 0.5 m altitude), its yaw up to 100° off the target's
    bearing (the target may start outside the image or behind the camera), moving at up to
    1.5 m/s, and t_f from a mean speed of 0.7-4 m/s on the L1 distance, in [1.5, 50] s."""
    cam = Camera.from_config(cfg)
    P = rng.uniform([-30, -30, 1.0], [30, 30, 15.0])
    facing = rng.uniform(-np.pi, np.pi)
    depth = rng.uniform(2.0, 9.0)
    d = np.array([rng.uniform(-0.45, 0.45) * depth, rng.uniform(-0.3, 0.3) * depth, depth])
    pg, yaw = goal_pose(cam, P, facing, d)
    xg = goal_state(pg, yaw)
    dist = rng.uniform(3.0, 25.0)
    az = rng.uniform(-np.pi, np.pi)
    el = rng.uniform(-0.5, 0.7)
    p0 = pg + dist * np.array([np.cos(az) * np.cos(el), np.sin(az) * np.cos(el), np.sin(el)])
    p0[2] = max(p0[2], 0.5)
    yaw0 = np.arctan2(P[1] - p0[1], P[0] - p0[0]) + rng.uniform(-1.75, 1.75)
    v0 = rng.uniform(-1.5, 1.5, 3) * rng.uniform() ** 2
    x0 = np.array([*p0, 0, 0, yaw0, *v0])
    t_f = min(PLANNER_TF_MAX, max(1.5, np.abs(p0 - pg).sum() / rng.uniform(0.7, 4.0)))
    return x0, xg, P, t_f


GENERATORS = {"bench": random_problem, "field": field_problem}


def random_problems(cfg, n: int, seed: int, generator: str = "bench"):
    """n problems of :func:`random_problem` (or of ``GENERATORS[generator]``) from
    ``default_rng(seed)``; the bench generator's with the target at least 1 m in front of
    the camera at the start (the field generator keeps every draw)."""
    cam = Camera.from_config(cfg)
    rng = np.random.default_rng(seed)
    gen = GENERATORS[generator]
    out = []
    while len(out) < n:
        x0, xg, P, t_f = gen(cfg, rng)
        if generator != "bench" or cam.point_in_camera(x0, P)[2] >= 1.0:
            out.append((x0, xg, P, t_f))
    return out


def _ipopt(nlp, cfg, x0, xg, P, t_f, start):
    xg = xg.copy()
    xg[5] = unwrap_near(xg[5], x0[5])
    if start == "cold":
        w = minimum_jerk(x0, xg, t_f, nlp.N, g=cfg.model.g, u_min=cfg.u_min, u_max=cfg.u_max)
    else:
        w = interpolate(x0, xg, t_f, nlp.N, g=cfg.model.g)
    p = nlp.params(xg, P, t_f / nlp.N, np.zeros(3))
    lbx, ubx = nlp.bounds(x0, xg)
    w0 = np.clip(nlp.pack_w(w.x, w.u), lbx, ubx)
    _, f, stats, dt = nlp.solve(w0, p, lbx, ubx)
    return f, bool(stats.get("success")), int(stats.get("iter_count", -1)), dt


def outcome(ref_success: bool, ref_objective: float, c_status: int, c_objective: float) -> str:
    """How a C solve compares with IPOPT's on one problem: "same" optimum (0.1 %), C's
    local optimum "lower" or "higher", "only_ipopt_failed", "both_failed", and for C's
    failures where IPOPT succeeded "only_c_failed" or, when the budget cut C short at a
    feasible iterate whose objective is within 0.1 % of IPOPT's or lower (the plan a
    flight flies then), "only_c_cut_short_at_optimum"."""
    tol = 1e-3 * abs(ref_objective)
    c_success = c_status == OK
    if not ref_success:
        return "only_ipopt_failed" if c_success else "both_failed"
    if not c_success:
        at_opt = c_status == PLANNER_CUT_SHORT and c_objective <= ref_objective + tol
        return "only_c_cut_short_at_optimum" if at_opt else "only_c_failed"
    if abs(c_objective - ref_objective) <= tol:
        return "same"
    return "lower" if c_objective < ref_objective else "higher"


def _robustness(cfg, pl, n: int, generator: str = "bench", repeat: int = 1):
    """Cold C and IPOPT (solve_ovs, from the PBVS poses) on n random problems: a line with
    the counts and C's cold times (each the fastest of ``repeat`` solves)."""
    _progress(f"{n} random problems ({generator} generator), C and IPOPT")
    cases = random_problems(cfg, n, seed=1, generator=generator)
    count = dict.fromkeys(("same", "lower", "higher", "only_c_failed",
                           "only_c_cut_short_at_optimum", "only_ipopt_failed", "both_failed"), 0)
    times, cpu = [], []
    for x0, xg, P, t_f in cases:
        t_c = c_c = np.inf
        for _ in range(repeat):
            pl.reset()
            s = pl.solve(x0, xg, P, t_f)
            t_c = min(t_c, pl.last_solve_ns * 1e-6)
            c_c = min(c_c, pl.last_solve_cpu_ns * 1e-6)
        times.append(t_c)
        cpu.append(c_c)
        ref = solve_ovs(cfg, x0, xg, P, t_f)
        count[outcome(ref.success, ref.objective, s.status, s.objective)] += 1
    m, p95, mx = _stats(times)
    p99 = float(np.percentile(times, 99))
    cm, c95, cmx = _stats(cpu)
    c99 = float(np.percentile(cpu, 99))
    cut = count["only_c_cut_short_at_optimum"]
    c_fail = count["only_c_failed"] + cut
    ok_c = n - c_fail - count["both_failed"]
    ok_ip = n - count["only_ipopt_failed"] - count["both_failed"]
    return (f"random problems ({generator} generator, seed 1, n = {n}, config {cfg.name}): "
            f"C succeeded {ok_c}, IPOPT {ok_ip}; same optimum {count['same']}, C's local "
            f"optimum lower {count['lower']}, higher {count['higher']}; only C failed {c_fail} "
            f"({cut} of them cut short by the budget at a feasible iterate within 0.1 % of "
            f"IPOPT's objective, the plan a flight flies), only IPOPT "
            f"{count['only_ipopt_failed']}, both {count['both_failed']}; C cold median "
            f"{m:.2f} ms, p95 {p95:.2f} ms, p99 {p99:.2f} ms, max {mx:.2f} ms" + (f" (each the fastest of {repeat})" if repeat > 1 else "")
            + f"; its thread CPU time median {cm:.2f} ms, p95 {c95:.2f} ms, p99 {c99:.2f} ms, "
            f"max {cmx:.2f} ms (not inflated by other processes on a loaded host)")


def run(args) -> int:
    cfg = bench_config(args.config, getattr(args, "constraints", None))
    if args.N is not None and args.N != cfg.planner.N:
        cfg = dataclasses.replace(cfg, planner=dataclasses.replace(cfg.planner, N=int(args.N)))
    per_tf = max(1, -(-int(getattr(args, "solves", 52) or 52) // len(T_F)))
    repeat = int(getattr(args, "repeat", 1) or 1)
    sc = load_scenario("paper-sim")
    rng = np.random.default_rng(2026)
    names = ("cold", "warm", "ipopt", "ipopt_pbvs")
    rec = {k: [] for k in names}
    it = {k: [] for k in names}
    qpit = {k: [] for k in ("cold", "warm")}
    fails = {k: 0 for k in names}
    rel = []
    with tempfile.TemporaryDirectory() as d:
        folder = Path(d)
        _progress(f"building the planner (N = {cfg.planner.N})")
        codegen.generate(cfg, folder)
        codegen.compile_library(folder)
        pl = Planner(folder)
        _progress("building the IPOPT NLP (not timed)")
        nlp = build_nlp(cfg)
        _progress(f"{per_tf * len(T_F)} cold + warm C solves and IPOPT solves from two starts")
        for t_f in T_F:
            for _ in range(per_tf):
                xg, P = sc.goal(cfg, rng)
                xg2 = xg.copy()
                xg2[[0, 1, 2]] += rng.normal(0.0, 0.05, 3)
                xg2[5] += rng.normal(0.0, 0.02)
                # every timing is the fastest of `repeat` runs, for C and IPOPT alike
                t_cold = t_warm = np.inf
                for _ in range(repeat):
                    pl.reset()
                    s = pl.solve(sc.x0, xg, P, t_f)
                    t_cold = min(t_cold, pl.last_solve_ns * 1e-6)
                    s2 = pl.solve(sc.x0, xg2, P, t_f)
                    t_warm = min(t_warm, pl.last_solve_ns * 1e-6)
                for name, t, sol in (("cold", t_cold, s), ("warm", t_warm, s2)):
                    rec[name].append(t)
                    it[name].append(sol.iterations)
                    qpit[name].append(sol.qp_iterations)
                    fails[name] += not sol.success
                for name, start in (("ipopt", "cold"), ("ipopt_pbvs", "pbvs")):
                    runs = [_ipopt(nlp, cfg, sc.x0, xg, P, t_f, start) for _ in range(repeat)]
                    f_ip, ok, n_ip, _ = runs[-1]
                    rec[name].append(min(r[3] for r in runs) * 1e3)
                    it[name].append(n_ip)
                    fails[name] += not ok
                    if ok and s.success and start == "cold":
                        rel.append(abs(s.objective - f_ip) / abs(f_ip))
        robust = (_robustness(cfg, pl, args.random, getattr(args, "generator", "bench") or "bench",
                              repeat) if getattr(args, "random", 0) else "")
    n = len(rec["cold"])
    print(f"tavn-gen bench planner: N = {cfg.planner.N}, RK4 substeps {cfg.planner.rk4_substeps}, "
          f"{n} problems (paper-sim, noisy goals, t_f in {list(T_F)} s)")
    print("C timed with perf_counter_ns around the ctypes call; IPOPT: PlannerNLP.solve alone"
          + (f"; each the fastest of {repeat} runs" if repeat > 1 else ""))
    if cfg.constraints is not None:
        rows = ", ".join(f"{lo if lo is not None else '-inf'} <= {name} <= "
                         f"{hi if hi is not None else 'inf'}"
                         for name, _, lo, hi in cfg.constraints.rows())
        print(f"soft state constraints: {rows} (weight {cfg.constraints.weight:g}); "
              f"IPOPT on the same NLP with slacks")
    print(f"{'':30s}{'median ms':>11s}{'p95 ms':>9s}{'p99 ms':>9s}{'max ms':>9s}{'iter med':>10s}"
          f"{'iter max':>10s}{'failed':>8s}")
    for name, label in (("cold", "C planner, cold"), ("warm", "C planner, warm"),
                        ("ipopt", "IPOPT (MUMPS), same start"),
                        ("ipopt_pbvs", "IPOPT (MUMPS), PBVS start")):
        m, p95, mx = _stats(rec[name])
        p99 = float(np.percentile(rec[name], 99))
        print(f"{label:30s}{m:11.2f}{p95:9.2f}{p99:9.2f}{mx:9.2f}{np.median(it[name]):10.0f}"
              f"{max(it[name]):10d}{fails[name]:8d}")
    # QP iterations: active-set changes, or with state rows interior-point iterations and
    # exact row solves
    for name in ("cold", "warm"):
        per = np.asarray(qpit[name], float) / np.maximum(1, np.asarray(it[name], float))
        print(f"C {name}: QP iterations per solve median {np.median(qpit[name]):.0f}, max "
              f"{max(qpit[name])}; per SQP iteration median {np.median(per):.1f}, max {per.max():.1f}"
              + (" (with state rows: interior-point iterations and exact row solves)"
                 if cfg.constraints is not None else ""))
    best = np.minimum(rec["ipopt"], rec["ipopt_pbvs"])
    ip = float(np.median(best))
    print(f"ratio IPOPT / C (medians; IPOPT: the faster start per problem, median {ip:.2f} ms): "
          f"cold {ip / _stats(rec['cold'])[0]:.0f}x, warm {ip / _stats(rec['warm'])[0]:.0f}x")
    if rel:
        print(f"same NLP: |f_C - f_IPOPT| / f_IPOPT max {max(rel):.1e} over {len(rel)} cold solves")
    print(f"sizeof({cfg.prefix}_planner) = {pl.sizeof} bytes")
    if robust:
        print(robust)
    return 0 if fails["cold"] == 0 and fails["warm"] == 0 else 1
