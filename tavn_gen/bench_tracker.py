"""``tavn-gen bench tracker``: time the generated RTI tracker in a closed-loop flight.

The tracker is built (for ``--N`` if it differs from the config) into a temp dir; a small
C harness (``templates/bench_tracker.c.j2``) times each call with CLOCK_MONOTONIC in C.
The flight runs on the NumPy reference model at 100 Hz: hover → a point 5 m away with
a 90° yaw along a smooth moving reference, then a slow circle.  The peer is CasADi's
``sqpmethod`` (qpsol ``qrqp``, ``max_iter`` 1) on the same OCP, warm-started from its
previous solution, as generated C code timed by the same harness.  The peer is
Gauss-Newton like the tracker: its ``hess_lag`` is the (constant, diagonal) Hessian of the
least-squares cost without the constraints' curvature, so both solve the identical QP per
iteration (checked on the first step: the same u0).
"""
from __future__ import annotations

import ctypes
import dataclasses
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import casadi as ca
import jinja2
import numpy as np

from . import codegen, reference
from .binding import Library, Tracker
from .config import load_config

_D = ctypes.POINTER(ctypes.c_double)


def _progress(msg: str):
    print(f"  ... {msg}", file=sys.stderr, flush=True)


def reference_at(t: float, goal_dist=5.0, T_move=4.0):
    """Moving reference: smoothstep to (5, 0, 0) with yaw 90°, then a 1 m circle at 0.3 rad/s."""
    x = np.zeros(9)
    if t < T_move:
        s = t / T_move
        b = s * s * (3 - 2 * s)
        x[0] = goal_dist * b
        x[5] = 0.5 * np.pi * b
    else:
        w = 0.3 * (t - T_move)
        x[0] = goal_dist + np.sin(w)
        x[1] = 1.0 - np.cos(w)
        x[5] = 0.5 * np.pi + 0.2 * np.sin(w)
    return x


def _harness(folder: Path, prefix: str) -> ctypes.CDLL:
    tpl = Path(codegen.resources.files("tavn_gen.templates")) / "bench_tracker.c.j2"
    src = jinja2.Template(tpl.read_text(), undefined=jinja2.StrictUndefined).render(prefix=prefix)
    c = folder / "bench_harness.c"
    c.write_text(src)
    so = folder / "bench_harness.so"
    # linked by its path: the library has no soname, so the harness needs exactly this
    # file (with -l the loader reuses an already loaded lib<prefix>.so of another build)
    subprocess.run(["gcc", "-std=c99", "-O2", "-fPIC", "-shared", "-o", str(so), str(c),
                    f"-I{folder}", str(folder / f"lib{prefix}.so")],
                   check=True, capture_output=True)
    return ctypes.CDLL(str(so))


def _peer(cfg, folder: Path):
    """CasADi sqpmethod + qrqp, 1 iteration, on the tracker's OCP; generated and compiled."""
    from . import model
    t = cfg.tracker
    N, nx, nu = t.N, 9, 4
    F = model.discrete_step(cfg, t.rk4_substeps)
    F = F.expand()
    X = ca.MX.sym("X", nx, N + 1)   # MX: one copy of the stage function in the generated code
    U = ca.MX.sym("U", nu, N)
    p = ca.MX.sym("p", nx + nx * (N + 1) + nu * N + 3)
    x0 = p[:nx]
    Xr = ca.reshape(p[nx:nx + nx * (N + 1)], nx, N + 1)
    Ur = ca.reshape(p[nx + nx * (N + 1):nx + nx * (N + 1) + nu * N], nu, N)
    fe = p[-3:]
    Q, R, P = (np.array(v) for v in (t.Q, t.R, t.P))
    J = 0
    g = [X[:, 0] - x0]
    for k in range(N):
        J += ca.sumsqr(np.sqrt(Q) * (X[:, k] - Xr[:, k])) + ca.sumsqr(np.sqrt(R) * (U[:, k] - Ur[:, k]))
        g.append(F(X[:, k], U[:, k], fe, t.dt) - X[:, k + 1])
    J += ca.sumsqr(np.sqrt(P) * (X[:, N] - Xr[:, N]))
    w = ca.vertcat(ca.vec(X), ca.vec(U))
    g = ca.vertcat(*g)
    # Gauss-Newton: lam_f * the cost Hessian (constant diagonal), no lam_g' d2g term
    h_cost = ca.DM(np.concatenate([np.tile(2 * Q, N), 2 * P, np.tile(2 * R, N)]))
    lam_f, lam_g = ca.MX.sym("lam_f"), ca.MX.sym("lam_g", g.shape[0])
    hess_gn = ca.Function("peer_hess_gn", [w, p, lam_f, lam_g], [lam_f * ca.diag(h_cost)],
                          ["x", "p", "lam_f", "lam_g"], ["hess"])
    opts = {"qpsol": "qrqp", "max_iter": 1, "hess_lag": hess_gn, "print_header": False, "print_iteration": False,
            "print_time": False, "print_status": False, "error_on_fail": False,
            "qpsol_options": {"print_iter": False, "print_header": False, "print_info": False,
                              "error_on_fail": False}}
    S = ca.nlpsol("peer", "sqpmethod", {"x": w, "f": J, "g": g, "p": p}, opts)
    lbw = np.concatenate([-np.inf * np.ones(nx * (N + 1)), np.tile(cfg.u_min, N)])
    ubw = np.concatenate([np.inf * np.ones(nx * (N + 1)), np.tile(cfg.u_max, N)])
    ng = nx * (N + 1)
    S.generate("peer.c", {"with_header": False})
    return S, lbw, ubw, ng


class _PeerC:
    """The generated peer solver called through the harness (timed in C)."""

    def __init__(self, S, folder: Path, harness):
        import shutil
        src = Path("peer.c")
        shutil.move(str(src), folder / "peer.c")
        so = folder / "peer.so"
        subprocess.run(["gcc", "-O3", "-fPIC", "-shared", "-o", str(so), str(folder / "peer.c"), "-lm"],
                       check=True, capture_output=True)
        self.lib = ctypes.CDLL(str(so))
        ll = ctypes.c_longlong
        sz = [ll(), ll(), ll(), ll()]
        self.lib.peer_work(*[ctypes.byref(v) for v in sz])
        self.n_in, self.n_out = S.n_in(), S.n_out()
        self.sizes_in = [S.nnz_in(i) for i in range(self.n_in)]
        self.sizes_out = [S.nnz_out(i) for i in range(self.n_out)]
        self.ins = [np.zeros(n) for n in self.sizes_in]
        self.outs = [np.zeros(n) for n in self.sizes_out]
        self.arg = (_D * max(sz[0].value, self.n_in))(*[x.ctypes.data_as(_D) for x in self.ins])
        self.res = (_D * max(sz[1].value, self.n_out))(*[x.ctypes.data_as(_D) for x in self.outs])
        self.iw = (ctypes.c_longlong * max(sz[2].value, 1))()
        self.w = (ctypes.c_double * max(sz[3].value, 1))()
        self.names_in = [S.name_in(i) for i in range(self.n_in)]
        self.names_out = [S.name_out(i) for i in range(self.n_out)]
        self.harness = harness
        self.fn = ctypes.cast(self.lib.peer, ctypes.c_void_p)
        self.ns = (ctypes.c_longlong * 2)()
        if hasattr(self.lib, "peer_checkout"):
            self.lib.peer_checkout()

    def __call__(self, **kw):
        for i, n in enumerate(self.names_in):
            if n in kw:
                self.ins[i][:] = np.asarray(kw[n], float).ravel()
        s = self.harness.bench_casadi(self.fn, self.arg, self.res, self.iw, self.w, self.ns)
        return s, {n: self.outs[i].copy() for i, n in enumerate(self.names_out)}, self.ns[0]


def _stage_only_text(cfg, folder: Path) -> int:
    """Text bytes of the tracker's stage function compiled alone (the share of the model
    object the tracker links; the library's model object also holds the planner's)."""
    f = codegen.model_functions(cfg)[0]
    cg = ca.CodeGenerator("stage_only.c", {"casadi_real": "double", "casadi_int": "long long int",
                                           "prefix": f"{cfg.prefix}_so_"})
    cg.add(f)
    cg.generate(str(folder) + "/")
    obj = folder / "stage_only.o"
    subprocess.run(["gcc", "-std=c99", "-O3", "-fPIC", "-c", str(folder / "stage_only.c"), "-o", str(obj)],
                   check=True, capture_output=True)
    out = subprocess.run(["size", str(obj)], capture_output=True, text=True, check=True).stdout
    return int(out.splitlines()[1].split()[0])


def _text(size_out: str, name: str) -> int:
    for line in size_out.splitlines()[1:]:
        if line.split()[-1].endswith("/" + name):
            return int(line.split()[0])
    return 0


def _stats(ns):
    a = np.asarray(ns, float) / 1e3
    return np.median(a), np.percentile(a, 99), a.max()


def _flight(cfg, steps, control, f_true):
    """100 Hz closed loop on the NumPy model; control(x, t) -> u."""
    x = np.zeros(9)
    for i in range(steps):
        u = control(x, i * 0.01)
        x = reference.rk4(cfg, x, u, f_true, 0.01, 1)
    return x


IMAGE_TARGET = np.array([10.0, 10.0, -3.0])   # in view over the whole bench flight


def _image_term_steps(cfg, weight: float, steps: int, f_true) -> tuple[list, int]:
    """Step times (ns, in C) of the perception-aware tracker (image_weight = weight, the
    target at IMAGE_TARGET) on the bench flight, and its non-zero statuses."""
    cfg = dataclasses.replace(cfg, tracker=dataclasses.replace(cfg.tracker, image_weight=weight))
    N, dt, p = cfg.tracker.N, cfg.tracker.dt, cfg.prefix
    hover = np.array([0.0, 0.0, 0.0, cfg.model.g])
    with tempfile.TemporaryDirectory() as d:
        folder = Path(d)
        _progress(f"building the perception-aware tracker (image_weight = {weight:g})")
        codegen.generate(cfg, folder)
        codegen.compile_library(folder)
        L = Library(folder)
        step_fn = getattr(_harness(folder, p), f"{p}_bench_step")
        step_fn.restype = ctypes.c_int
        t = Tracker(L)
        t.set_disturbance(f_true)
        t.set_target(IMAGE_TARGET)
        u0, ns, times, bad = np.zeros(4), (ctypes.c_longlong * 2)(), [], 0

        def control(x, time):
            nonlocal bad
            for k in range(N + 1):
                t.set_reference(k, reference_at(time + k * dt), hover if k < N else None)
            xc = np.ascontiguousarray(x)
            bad += step_fn(t.handle, xc.ctypes.data_as(_D), u0.ctypes.data_as(_D), ns) != 0
            times.append(ns[0])
            return u0.copy()

        _progress(f"{steps} closed-loop steps with the image term")
        _flight(cfg, steps, control, f_true)
    return times, bad


def parse_constraints(spec: str) -> dict:
    """``key=value,...`` (the keys of a ``constraints:`` block, split by
    :func:`tavn_gen.bench_planner.parse_constraints`) as a dict, validated like a config
    block (ConfigError naming the key and its range)."""
    from .bench_planner import parse_constraints as split
    from .config import default_dict, from_dict
    out = split(spec)
    d = default_dict()
    d["constraints"] = out
    from_dict(d)    # validates the keys and their ranges
    return out


def _constrained_steps(cfg, rows: dict, steps: int, f_true) -> dict:
    """Times (ns, in C) of the tracker with the soft state constraints ``rows`` on the
    bench flight, step by step and then preparation + feedback, its statuses, which
    feedbacks needed the rows (the QP's interior point, fallback 4) and the states."""
    from .config import ConstraintsConfig
    cfg = dataclasses.replace(cfg, constraints=ConstraintsConfig(**rows))   # rows: validated
    N, dt, p = cfg.tracker.N, cfg.tracker.dt, cfg.prefix
    hover = np.array([0.0, 0.0, 0.0, cfg.model.g])
    out = {"ns": [], "status": [], "qp_iter": [], "x": [], "prep": [], "fb": [], "rows": []}
    with tempfile.TemporaryDirectory() as d:
        folder = Path(d)
        _progress(f"building the tracker with state constraints {rows}")
        codegen.generate(cfg, folder)
        codegen.compile_library(folder)
        L = Library(folder)
        H = _harness(folder, p)
        step_fn, split_fn = getattr(H, f"{p}_bench_step"), getattr(H, f"{p}_bench_split")
        step_fn.restype = split_fn.restype = ctypes.c_int
        u0, ns = np.zeros(4), (ctypes.c_longlong * 2)()

        def tracker_control(split):
            t = Tracker(L)
            t.set_disturbance(f_true)

            def control(x, time):
                for k in range(N + 1):
                    t.set_reference(k, reference_at(time + k * dt), hover if k < N else None)
                xc = np.ascontiguousarray(x)
                if split:
                    split_fn(t.handle, xc.ctypes.data_as(_D), u0.ctypes.data_as(_D), ns)
                    out["prep"].append(ns[0])
                    out["fb"].append(ns[1])
                    out["rows"].append(t.qp_info()[1] == 4)    # untimed
                else:
                    out["status"].append(step_fn(t.handle, xc.ctypes.data_as(_D),
                                                 u0.ctypes.data_as(_D), ns))
                    out["ns"].append(ns[0])
                    out["qp_iter"].append(t.qp_info()[0])
                    out["x"].append(x.copy())
                return u0.copy()
            return control

        _progress(f"{steps} closed-loop steps with the state constraints, then split")
        _flight(cfg, steps, tracker_control(False), f_true)
        _flight(cfg, steps, tracker_control(True), f_true)
        out["sizeof"] = Tracker(L).sizeof
    out["cfg"] = cfg
    return out


def run(args) -> int:
    cfg = load_config(args.config)
    if args.N is not None and args.N != cfg.tracker.N:
        cfg = dataclasses.replace(cfg, tracker=dataclasses.replace(cfg.tracker, N=int(args.N)))
    steps = int(args.steps)
    if steps < 1:
        raise ValueError("--steps must be >= 1")
    N, dt, p = cfg.tracker.N, cfg.tracker.dt, cfg.prefix
    f_true = np.array([0.3, -0.2, 0.1])
    hover = np.array([0.0, 0.0, 0.0, cfg.model.g])
    with tempfile.TemporaryDirectory() as d:
        folder = Path(d)
        _progress(f"building the tracker (N = {N})")
        codegen.generate(cfg, folder)
        codegen.compile_library(folder)
        L = Library(folder)
        H = _harness(folder, p)
        step_fn = getattr(H, f"{p}_bench_step")
        split_fn = getattr(H, f"{p}_bench_split")
        H.bench_casadi = getattr(H, f"{p}_bench_casadi")
        for f in (step_fn, split_fn, H.bench_casadi):
            f.restype = ctypes.c_int
        ns = (ctypes.c_longlong * 2)()
        rec = {"step": [], "prep": [], "fb": [], "status": [], "qp_iter": []}

        def tracker_control(split):
            t = Tracker(L)
            t.set_disturbance(f_true)
            u0 = np.zeros(4)

            def control(x, time):
                for k in range(N + 1):
                    t.set_reference(k, reference_at(time + k * dt), hover if k < N else None)
                xc = np.ascontiguousarray(x)
                if split:
                    s = split_fn(t.handle, xc.ctypes.data_as(_D), u0.ctypes.data_as(_D), ns)
                    rec["prep"].append(ns[0])
                    rec["fb"].append(ns[1])
                    rec["qp_iter"].append(t.qp_info()[0])   # untimed (not in the step flight)
                else:
                    s = step_fn(t.handle, xc.ctypes.data_as(_D), u0.ctypes.data_as(_D), ns)
                    rec["step"].append(ns[0])
                rec["status"].append(s)
                rec.setdefault("u_first", u0.copy())
                return u0.copy()
            return control

        _progress(f"{steps} closed-loop steps with {p}_tracker_step, then with preparation + feedback")
        x_end = _flight(cfg, steps, tracker_control(False), f_true)
        _flight(cfg, steps, tracker_control(True), f_true)
        # peer: CasADi sqpmethod + qrqp, 1 iteration, generated C
        cwd = Path.cwd()
        import os
        os.chdir(folder)
        try:
            _progress("generating the CasADi peer (sqpmethod + qrqp, Gauss-Newton)")
            S, lbw, ubw, ng = _peer(cfg, folder)
            t0 = time.monotonic()
            _progress("compiling the peer's generated C (-O3; about 10-30 s)")
            peer = _PeerC(S, folder, H)
            _progress(f"compiled in {time.monotonic() - t0:.0f} s; {steps} closed-loop steps with the peer")
        finally:
            os.chdir(cwd)
        nw = lbw.size
        state = {"w": np.concatenate([np.zeros(9 * (N + 1)), np.tile(hover, N)]),
                 "lam_g": np.zeros(ng), "lam_x": np.zeros(nw)}
        peer_ns, peer_fail = [], 0

        def peer_control(x, time):
            nonlocal peer_fail
            Xr = np.concatenate([reference_at(time + k * dt) for k in range(N + 1)])
            pv = np.concatenate([x, Xr, np.tile(hover, N), f_true])
            s, out, t_ns = peer(x0=state["w"], p=pv, lbx=lbw, ubx=ubw, lbg=np.zeros(ng),
                                ubg=np.zeros(ng), lam_x0=state["lam_x"], lam_g0=state["lam_g"])
            peer_ns.append(t_ns)
            w = out["x"]
            if s != 0 or not np.all(np.isfinite(w)):
                peer_fail += 1
                return np.clip(state["w"][9 * (N + 1):9 * (N + 1) + 4], cfg.u_min, cfg.u_max)
            state.update(w=w, lam_g=out["lam_g"], lam_x=out["lam_x"])
            u_peer = np.clip(w[9 * (N + 1):9 * (N + 1) + 4], cfg.u_min, cfg.u_max)
            state.setdefault("u_first", u_peer)
            return u_peer

        x_peer = _flight(cfg, steps, peer_control, f_true)
        size_out = subprocess.run(["size"] + sorted(str(o) for o in folder.glob(f"{p}_*.o")),
                                  capture_output=True, text=True, check=True).stdout
        t_sizeof = Tracker(L).sizeof
        stage_text = _stage_only_text(cfg, folder)
    s_step, s_fb, s_prep, s_peer = (_stats(rec["step"]), _stats(rec["fb"]), _stats(rec["prep"]),
                                    _stats(peer_ns))
    n_bad = sum(1 for s in rec["status"] if s != 0)
    print(f"tavn-gen bench tracker: N = {N}, dt = {dt} s, {steps} closed-loop steps at 100 Hz "
          f"(NumPy reference model), times in µs measured in C (CLOCK_MONOTONIC)")
    print(f"{'':34s}{'median':>10s}{'p99':>10s}{'max':>10s}")
    for name, s in ((f"{p}_tracker_step", s_step), (f"{p}_tracker_preparation", s_prep),
                    (f"{p}_tracker_feedback", s_fb),
                    ("CasADi sqpmethod+qrqp (1 it, C)", s_peer)):
        print(f"{name:34s}{s[0]:10.1f}{s[1]:10.1f}{s[2]:10.1f}")
    if getattr(args, "long", False):     # the tail: bounded worst case over >= 100 000 steps
        print(f"tail over {steps} steps (µs):")
        for name, ns in ((f"{p}_tracker_step", rec["step"]), (f"{p}_tracker_preparation", rec["prep"]),
                         (f"{p}_tracker_feedback", rec["fb"]), ("CasADi peer", peer_ns)):
            a = np.asarray(ns, float) / 1e3
            print(f"  {name:32s} p99.9 {np.percentile(a, 99.9):8.1f}   max {a.max():8.1f}   "
                  f"(steps above 1 ms: {int((a > 1e3).sum())})")
    print(f"ratio peer / step (median): {s_peer[0] / s_step[0]:.1f}x; "
          f"peer / feedback: {s_peer[0] / s_fb[0]:.1f}x")
    print(f"same problem: first-step u0 of tracker and peer (identical start) differ by "
          f"{np.abs(rec['u_first'] - state.get('u_first', np.nan)).max():.1e}")
    it = np.asarray(rec["qp_iter"])
    split = np.asarray(rec["prep"], float) + np.asarray(rec["fb"], float)
    slow = split >= np.percentile(split, 99)
    print(f"QP active-set iterations (= factorisations after the first) per step "
          f"(preparation + feedback flight): "
          f"{', '.join(f'{n}: {c}' for n, c in zip(*np.unique(it, return_counts=True)))}; "
          f"mean {it[slow].mean():.1f} in its steps at or above the p99")
    print(f"tracker non-zero statuses: {n_bad} of {2 * steps}; peer failures: {peer_fail}")
    print(f"final position error: tracker {np.linalg.norm(x_end[:3] - reference_at(steps * 0.01)[:3]):.3f} m, "
          f"peer {np.linalg.norm(x_peer[:3] - reference_at(steps * 0.01)[:3]):.3f} m")
    w = getattr(args, "image_weight", None)
    if w is not None:
        img_ns, img_bad = _image_term_steps(cfg, float(w), steps, f_true)
        s_img = _stats(img_ns)
        name = f"{p}_tracker_step + image (w {w:g})"
        print(f"{name:34s}{s_img[0]:10.1f}{s_img[1]:10.1f}{s_img[2]:10.1f}")
        print(f"ratio with / without the image term (median step): {s_img[0] / s_step[0]:.2f}x; "
              f"non-zero statuses with it: {img_bad} of {steps}")
    rows = getattr(args, "constraints", None)
    if rows is not None:
        c = _constrained_steps(cfg, rows, steps, f_true)
        s_sc = _stats(c["ns"])
        X = np.array(c["x"])
        viol = 0.0
        for name, idx, lo, hi in c["cfg"].constraints.rows():
            y = np.linalg.norm(X[:, 6:9], axis=1) if name == "speed" else X[:, idx[0]]
            if lo is not None:
                viol = max(viol, float(np.max(lo - y)))
            if hi is not None:
                viol = max(viol, float(np.max(y - hi)))
        rows_fb = np.asarray(c["rows"], bool)
        fb = np.asarray(c["fb"], float)
        print(f"with the constraints {rows}:")
        for name, v in ((f"{p}_tracker_step", c["ns"]), (f"{p}_tracker_preparation", c["prep"]),
                        (f"{p}_tracker_feedback", fb),
                        ("  feedback, rows in the QP", fb[rows_fb]),
                        ("  feedback, no row violated", fb[~rows_fb])):
            if len(v):
                m = _stats(v)
                print(f"{name:34s}{m[0]:10.1f}{m[1]:10.1f}{m[2]:10.1f}")
        print(f"ratio with / without the constraints (median step): {s_sc[0] / s_step[0]:.2f}x; "
              f"feedbacks whose QP needed the rows (interior point): {int(rows_fb.sum())} of "
              f"{steps}, max QP iterations {int(np.max(c['qp_iter']))}; non-zero statuses: "
              f"{sum(1 for v in c['status'] if v != 0)} of {steps}")
        print(f"largest violation flown {max(viol, 0.0):.4f} (tolerance "
              f"{c['cfg'].constraints.tolerance:g}); max speed flown "
              f"{np.linalg.norm(X[:, 6:9], axis=1).max():.3f} m/s, max x {X[:, 0].max():.3f} m; "
              f"sizeof({p}_tracker) with the rows {c['sizeof']} bytes")
    print(f"sizeof({p}_tracker) = {t_sizeof} bytes")
    own = sum(_text(size_out, f"{p}_{n}.o") for n in ("tracker", "qp", "status"))
    print(f"tracker code (text): {p}_tracker.o + {p}_qp.o + {p}_status.o = {own} bytes, "
          f"its stage function compiled alone {stage_text} bytes; total {own + stage_text} bytes")
    print("object code (size):")
    for line in size_out.splitlines():
        print("  " + line.replace(str(folder) + "/", ""))
    return 0
