"""OVS global planner (paper eq. 4, docs/design.md §4): a multiple-shooting NLP solved by IPOPT.

    min  Σ_{k=0}^{N−1} ½(x_k−x_N)ᵀQ(x_k−x_N) + ½(u_k−u_ref)ᵀR(u_k−u_ref) + ½ e(x_k)ᵀH e(x_k)
    s.t. x_{k+1} = RK4(x_k, u_k, f_ext, t_f/N)   (tavn_gen.model.rk4_expr, planner substeps)
         x_0 = start,  x_N = goal (yaw unwrapped next to the start yaw),  u_min ≤ u_k ≤ u_max
    e(x) = π(x, P_target) − p_i   (p_i = cfg.planner.pixel_target)

Because x_N is fixed to the goal, (x_k − x_N) = (x_k − r_k) with r_k = x_goal; the NLP
is built once per (config, N, substeps, IPOPT options) with the references r_k, the
target, p_i, the step h, f_ext, u_ref and the diagonal weights Q, R, H as parameters, so
the same solver also serves the "feasible PBVS" problem (r_k = the PBVS poses, H = 0)
and a benchmark can time :meth:`PlannerNLP.solve` (IPOPT alone).

On IPOPT failure :func:`solve_ovs` still returns a :class:`PlanResult` with
``success = False`` (the last iterate in ``trajectory``) and the PBVS interpolation in
``fallback``; callers that must fly should use ``result.fallback`` then.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from .camera import Camera
from .config import NU, NX, Config, ConfigError, check_tf
from .model import projection_expr, rk4_expr
from .pbvs import interpolate
from .rotations import unwrap_near
from .trajectory import Trajectory


class PlannerError(ValueError):
    """Invalid planner input (times, states, target placement, initial guess)."""


_DEFAULT_IPOPT = {
    "print_level": 0,
    "sb": "yes",
    "linear_solver": "mumps",
    "mu_strategy": "adaptive",
    "constr_viol_tol": 1e-10,
    "bound_relax_factor": 0.0,   # the returned u lie inside the box exactly
}


@dataclass
class PlanResult:
    """The planner's output; ``trajectory`` is the plan (or the last iterate on failure)."""
    trajectory: Trajectory
    pixels: np.ndarray            # (N+1, 2) projected target pixel at each node
    pixel_error: np.ndarray       # (N+1, 2) pixels − p_i
    objective: float
    status: str                   # IPOPT return status
    success: bool
    iterations: int
    solve_time_s: float           # wall time of the IPOPT call
    constraint_violation: float   # max |dynamics defect| at the returned point
    kkt: float                    # final dual infeasibility reported by IPOPT
    cost_terms: dict              # {"state", "control", "image"} parts of the objective
    fallback: Trajectory          # the PBVS interpolation (fly this when success is False)
    solver: str = "ipopt"
    x_goal: np.ndarray = field(default=None)  # the goal as used (yaw unwrapped)
    cut_short: bool = False       # C planner: budget spent, ``trajectory`` its best feasible iterate

    @property
    def pixel_error_norm(self) -> np.ndarray:
        return np.linalg.norm(self.pixel_error, axis=1)


def _finite(name, a, shape):
    a = np.asarray(a, dtype=float)
    if a.shape != shape or not np.all(np.isfinite(a)):
        raise PlannerError(f"{name}: expected {shape[0] if len(shape) == 1 else shape} finite "
                           f"numbers, got {np.asarray(a).tolist()!r}")
    return a


def _check_tf(t_f):
    return check_tf(t_f, "t_f", PlannerError)


class PlannerNLP:
    """The parametric multiple-shooting NLP and its IPOPT solver (one config, N, substeps)."""

    def __init__(self, cfg: Config, N: int | None = None, substeps: int | None = None,
                 ipopt_options: dict | None = None):
        self.cfg = cfg
        self.N = N = int(cfg.planner.N if N is None else N)
        self.substeps = int(cfg.planner.rk4_substeps if substeps is None else substeps)
        X = ca.SX.sym("X", NX, N + 1)
        U = ca.SX.sym("U", NU, N)
        Rf = ca.SX.sym("r", NX, N)          # state references of the stage cost
        P = ca.SX.sym("P_target", 3)
        pi = ca.SX.sym("p_i", 2)
        h = ca.SX.sym("h")
        fe = ca.SX.sym("f_ext", 3)
        ur = ca.SX.sym("u_ref", NU)
        q = ca.SX.sym("q", NX)
        r = ca.SX.sym("r_w", NU)
        hw = ca.SX.sym("h_w", 2)
        self._p_parts = [("r", NX * N), ("P", 3), ("p_i", 2), ("h", 1), ("f_ext", 3),
                         ("u_ref", NU), ("Q", NX), ("R", NU), ("H", 2)]
        params = ca.vertcat(ca.vec(Rf), P, pi, h, fe, ur, q, r, hw)
        # one RK4 interval as a function, mapped over the horizon
        xs, us = ca.SX.sym("xs", NX), ca.SX.sym("us", NU)
        F = ca.Function("F", [xs, us, fe, h], [rk4_expr(cfg, xs, us, fe, h, self.substeps)])
        Fm = F.map(N)
        Xn = Fm(X[:, :N], U, ca.repmat(fe, 1, N), ca.repmat(h, 1, N))
        g = ca.vec(Xn - X[:, 1:])
        ex = ca.SX.sym("ex", NX)
        proj = ca.Function("proj", [ex, P], [projection_expr(cfg, ex, P)])
        E = proj.map(N)(X[:, :N], ca.repmat(P, 1, N)) - ca.repmat(pi, 1, N)
        dX = X[:, :N] - Rf
        dU = U - ca.repmat(ur, 1, N)
        J_state = 0.5 * ca.sum2(ca.sum1(ca.repmat(q, 1, N) * dX ** 2))
        J_ctrl = 0.5 * ca.sum2(ca.sum1(ca.repmat(r, 1, N) * dU ** 2))
        J_img = 0.5 * ca.sum2(ca.sum1(ca.repmat(hw, 1, N) * E ** 2))
        w = ca.vertcat(ca.vec(X), ca.vec(U))
        g_sc, self.lbg_sc, self.ubg_sc, S, J_sc = self._state_constraints(cfg, X, N)
        if S is not None:   # soft state constraints: explicit slacks after (X, U)
            w = ca.vertcat(w, ca.vec(S))
        self.ns = 0 if S is None else S.numel()
        self.nw = w.numel()
        self.terms = ca.Function("terms", [w, params], [J_state, J_ctrl, J_img, g, E])
        opts = dict(_DEFAULT_IPOPT)
        opts.update({"max_iter": int(cfg.planner.max_iter), "tol": float(cfg.planner.tol)})
        if ipopt_options:
            opts.update(ipopt_options)
        self.ipopt_options = dict(opts)
        self.solver = ca.nlpsol("ovs_planner", "ipopt",
                                {"x": w, "p": params, "f": J_state + J_ctrl + J_img + J_sc,
                                 "g": ca.vertcat(g, g_sc)},
                                {"ipopt": opts, "print_time": False, "verbose": False})
        self.lbg = np.concatenate([np.zeros(g.numel()), self.lbg_sc])
        self.ubg = np.concatenate([np.zeros(g.numel()), self.ubg_sc])

    @staticmethod
    def _state_constraints(cfg, X, N):
        """The config's soft state constraints with explicit slacks s >= 0 at nodes 1..N:
        lo <= y + s_lo, y - s_hi <= hi, objective + weight * sum(s) (the exact l1 penalty
        of the C planner).  The speed is sqrt(|v|^2 + 1e-12) (smooth at rest)."""
        c = cfg.constraints
        if c is None:
            return ca.SX(0, 1), np.zeros(0), np.zeros(0), None, 0.0
        rows = c.rows()
        S = ca.SX.sym("S", 2 * len(rows), N)
        gs, lo_g, hi_g = [], [], []
        for j, (name, idx, lo, hi) in enumerate(rows):
            for k in range(1, N + 1):
                y = (ca.sqrt(ca.sumsqr(X[6:9, k]) + 1e-12) if name == "speed"
                     else X[idx[0], k])
                if lo is not None:
                    gs.append(y + S[2 * j, k - 1])
                    lo_g.append(lo)
                    hi_g.append(np.inf)
                if hi is not None:
                    gs.append(y - S[2 * j + 1, k - 1])
                    lo_g.append(-np.inf)
                    hi_g.append(hi)
        return (ca.vertcat(*gs), np.array(lo_g), np.array(hi_g), S,
                float(c.weight) * ca.sum1(ca.sum2(S)))

    # -- packing -------------------------------------------------------------------------
    def pack_w(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        return np.concatenate([np.asarray(x, float).reshape(-1), np.asarray(u, float).reshape(-1),
                               np.zeros(self.ns)])

    def unpack_w(self, w) -> tuple[np.ndarray, np.ndarray]:
        w = np.asarray(w, float).reshape(-1)
        n = NX * (self.N + 1)
        return w[:n].reshape(self.N + 1, NX), w[n:n + NU * self.N].reshape(self.N, NU)

    def params(self, refs, target_world, h, f_ext=None, Q=None, R=None, H=None,
               u_ref=None, pixel_target=None) -> np.ndarray:
        """The parameter vector; weights default to the config's (Q, R, diag H)."""
        c = self.cfg.planner
        refs = np.asarray(refs, float)
        if refs.shape == (NX,):
            refs = np.tile(refs, (self.N, 1))
        vals = {"r": refs.reshape(-1), "P": target_world, "p_i": c.pixel_target if
                pixel_target is None else pixel_target, "h": [h],
                "f_ext": np.zeros(3) if f_ext is None else f_ext,
                "u_ref": c.u_ref if u_ref is None else u_ref,
                "Q": c.Q if Q is None else Q, "R": c.R if R is None else R,
                "H": self.cfg.H.diagonal() if H is None else H}
        out = []
        for name, n in self._p_parts:
            v = np.asarray(vals[name], float).reshape(-1)
            if v.size != n:
                raise PlannerError(f"planner parameter {name}: expected {n} values, got {v.size}")
            out.append(v)
        return np.concatenate(out)

    def bounds(self, x0, x_goal) -> tuple[np.ndarray, np.ndarray]:
        """lbx, ubx: x_0 and x_N fixed, other states free, u in the config box."""
        N = self.N
        lx = np.full((N + 1, NX), -np.inf)
        ux = np.full((N + 1, NX), np.inf)
        lx[0] = ux[0] = x0
        lx[N] = ux[N] = x_goal
        lu = np.tile(self.cfg.u_min, (N, 1))
        uu = np.tile(self.cfg.u_max, (N, 1))
        lo, hi = self.pack_w(lx, lu), self.pack_w(ux, uu)
        hi[self.nw - self.ns:] = np.inf   # slacks >= 0
        return lo, hi

    # -- solving -------------------------------------------------------------------------
    def solve(self, w0, p, lbx, ubx) -> tuple[np.ndarray, float, dict, float]:
        """One IPOPT call: (w*, objective, IPOPT stats, wall time in s)."""
        t0 = time.perf_counter()
        sol = self.solver(x0=w0, p=p, lbx=lbx, ubx=ubx, lbg=self.lbg, ubg=self.ubg)
        dt = time.perf_counter() - t0
        return np.asarray(sol["x"]).reshape(-1), float(sol["f"]), self.solver.stats(), dt

    def evaluate(self, w, p) -> dict:
        Js, Jc, Ji, g, E = self.terms(w, p)
        return {"state": float(Js), "control": float(Jc), "image": float(Ji),
                "defects": np.asarray(g).reshape(-1), "pixel_error": np.asarray(E).T}


_CACHE: dict = {}


def build_nlp(cfg: Config, N: int | None = None, substeps: int | None = None,
              ipopt_options: dict | None = None) -> PlannerNLP:
    """The (cached) :class:`PlannerNLP` for this config, N, substeps and IPOPT options."""
    key = (cfg.hash(), N, substeps, tuple(sorted((ipopt_options or {}).items())))
    nlp = _CACHE.get(key)
    if nlp is None:
        nlp = _CACHE[key] = PlannerNLP(cfg, N, substeps, ipopt_options)
    return nlp


def _check_problem(cfg, x0, x_goal, target_world, t_f, f_ext):
    t_f = _check_tf(t_f)
    x0 = _finite("x0", x0, (NX,))
    xg = _finite("x_goal", x_goal, (NX,)).copy()
    P = _finite("target_world", target_world, (3,))
    fe = np.zeros(3) if f_ext is None else _finite("f_ext", f_ext, (3,))
    cam = Camera.from_config(cfg)
    zc = cam.point_in_camera(xg, P)[2]
    if not zc > 0.0:
        raise PlannerError(f"target_world {P.tolist()} is behind the camera at x_goal "
                           f"(camera-frame z = {zc:.3g} m; allowed z > 0)")
    xg[5] = unwrap_near(xg[5], x0[5])
    return x0, xg, P, t_f, fe


def _init_guess(nlp: PlannerNLP, init: Trajectory | None, start: Trajectory, t_nodes):
    if init is None:
        return start.x, start.u
    if not isinstance(init, Trajectory):
        raise PlannerError(f"init: expected a Trajectory, got {type(init).__name__}")
    if init.N == nlp.N and np.allclose(init.t, t_nodes, rtol=0, atol=1e-9):
        return init.x, init.u
    x, _ = init.sample(t_nodes)
    _, u = init.sample(t_nodes[:-1])
    return x, u


def _result(nlp, cfg, w, f, p, stats, dt, fallback, xg, P):
    x, u = nlp.unpack_w(w)
    ev = nlp.evaluate(w, p)
    t = np.linspace(0.0, fallback.t_f, nlp.N + 1)
    t[-1] = fallback.t_f
    traj = Trajectory(t=t, x=x, u=u, u_hover=np.array([0.0, 0.0, 0.0, cfg.model.g]))
    cam = Camera.from_config(cfg)
    pix = np.array([cam.project(xk, P) for xk in x])
    it = stats.get("iterations") or {}
    inf_du = it.get("inf_du") or [float("nan")]
    return PlanResult(
        trajectory=traj, pixels=pix, pixel_error=pix - np.asarray(cfg.planner.pixel_target),
        objective=f,
        status=str(stats.get("return_status", "unknown")), success=bool(stats.get("success")),
        iterations=int(stats.get("iter_count", -1)), solve_time_s=dt,
        constraint_violation=float(np.abs(ev["defects"]).max()),
        kkt=float(inf_du[-1]),
        cost_terms={k: ev[k] for k in ("state", "control", "image")},
        fallback=fallback, x_goal=xg)


def solve_ovs(cfg: Config, x0, x_goal, target_world, t_f: float, init: Trajectory | None = None,
              f_ext=None, ipopt_options: dict | None = None) -> PlanResult:
    """Plan the OVS trajectory from ``x0`` to ``x_goal`` over ``t_f`` (see module doc).

    IPOPT starts from ``init`` or else the PBVS poses, where it does best: 10 against 14
    median iterations from the C planner's minimum-jerk cold start on the paper-sim
    bench, and on 120 random problems it reaches the same optimum as the C planner in
    119 (from the minimum-jerk start it ends in a higher local optimum in 3).
    """
    x0, xg, P, t_f, fe = _check_problem(cfg, x0, x_goal, target_world, t_f, f_ext)
    nlp = build_nlp(cfg, ipopt_options=ipopt_options)
    pbvs = interpolate(x0, xg, t_f, nlp.N, g=cfg.model.g)
    xi, ui = _init_guess(nlp, init, pbvs, pbvs.t)
    p = nlp.params(xg, P, t_f / nlp.N, fe)
    lbx, ubx = nlp.bounds(x0, xg)
    w0 = np.clip(nlp.pack_w(xi, ui), lbx, ubx)
    w, f, stats, dt = nlp.solve(w0, p, lbx, ubx)
    return _result(nlp, cfg, w, f, p, stats, dt, pbvs, xg, P)


def solve_ovs_c(planner, cfg: Config, x0, x_goal, target_world, t_f: float,
                warm: bool = False) -> PlanResult:
    """The same NLP solved by the generated C planner (``tavn_gen.binding.Planner``).

    Cold started (:mod:`tavn_gen.initial_guess`) unless ``warm`` (then from the planner's
    previous solution).  On a solve failure ``success`` is False and ``trajectory`` is
    the C planner's stored fallback, the PBVS interpolation.
    """
    from .binding import PLANNER_CUT_SHORT
    x0, xg, P, t_f, _ = _check_problem(cfg, x0, x_goal, target_world, t_f, None)
    if not warm:
        planner.reset()
    t0 = time.perf_counter()
    sol = planner.solve(x0, xg, P, t_f)
    dt = time.perf_counter() - t0
    pbvs = interpolate(x0, xg, t_f, cfg.planner.N, g=cfg.model.g)
    traj = Trajectory(t=pbvs.t, x=sol.x, u=sol.u, u_hover=np.array([0.0, 0.0, 0.0, cfg.model.g]))
    cam = Camera.from_config(cfg)
    pix = np.array([cam.project(xk, P) for xk in sol.x])
    e = pix - np.asarray(cfg.planner.pixel_target)
    xg_u = sol.x[-1] if sol.success else xg
    Q, R, H = np.array(cfg.planner.Q), np.array(cfg.planner.R), np.diag(cfg.H)
    terms = {"state": float(0.5 * sum(Q @ (x - xg_u) ** 2 for x in sol.x[:-1])),
             "control": float(0.5 * sum(R @ (u - np.array(cfg.planner.u_ref)) ** 2 for u in sol.u)),
             "image": float(0.5 * sum(H @ ek ** 2 for ek in e[:-1]))}
    return PlanResult(trajectory=traj, pixels=pix, pixel_error=e, objective=sol.objective,
                      status=sol.message, success=sol.success, iterations=sol.iterations,
                      solve_time_s=dt, constraint_violation=sol.defect, kkt=sol.kkt,
                      cost_terms=terms, fallback=pbvs, solver="c", x_goal=xg,
                      cut_short=sol.status == PLANNER_CUT_SHORT)


class ProblemRefused(PlannerError, ConfigError):
    """The problem itself is invalid (the CLI exits 2): no solver is tried on it."""


START_RANGE_MIN = 0.3   # m: a start with the camera this near the target is at the target


def _check_start_view(cfg: Config, x0, target_world) -> None:
    """ProblemRefused when the camera is within START_RANGE_MIN of the target at x0: a
    start at the target position has no view to optimise.  A start facing away from the
    target is a valid problem (the image residual is bounded behind the camera)."""
    x = np.asarray(x0, float).ravel()
    P = np.asarray(target_world, float).ravel()
    if x.shape != (NX,) or P.shape != (3,) or not (np.isfinite(x).all() and np.isfinite(P).all()):
        return                                   # the solvers' own checks name the input
    r = float(np.linalg.norm(Camera.from_config(cfg).point_in_camera(x, P)))
    if not r >= START_RANGE_MIN:
        raise ProblemRefused(f"x0: the target {P.round(3).tolist()} is {r:.3g} m from the "
                             f"camera at the start; allowed >= {START_RANGE_MIN:g} m (a start "
                             "at the target: no OVS plan is computed)")


def solve_ovs_any(cfg: Config, x0, x_goal, target_world, t_f: float, planner=None
                  ) -> tuple[PlanResult, str]:
    """(result, note): the generated C planner when ``planner`` is given, IPOPT on the same
    NLP when it is not or its solve fails; ``note`` says why IPOPT was used.

    A problem the C planner refuses as invalid input (a negative status, e.g. the target
    behind the camera at the start) is not handed to IPOPT: :class:`ProblemRefused`.
    Only solve outcomes (positive statuses) fall back."""
    from .binding import TrackerError
    note = ""
    _check_start_view(cfg, x0, target_world)
    if planner is not None:
        try:
            r = solve_ovs_c(planner, cfg, x0, x_goal, target_world, t_f)
        except TrackerError as e:
            if e.status < 0:
                raise ProblemRefused(f"C planner refused the problem: {e}") from None
            note = f"C planner: {e}; solved with IPOPT"
        else:
            if r.success:
                return r, ""
            note = f"C planner: {r.status}; solved with IPOPT"
    return solve_ovs(cfg, x0, x_goal, target_world, t_f), note


def solve_feasible_pbvs(cfg: Config, x0, x_goal, target_world, t_f: float, Q=None, R=None,
                        f_ext=None, ipopt_options: dict | None = None) -> PlanResult:
    """A dynamically feasible PBVS: the same NLP with H = 0 following the PBVS poses.

    Stage cost ½(x_k − r_k)ᵀQ(x_k − r_k) + ½(u_k − u_ref)ᵀR(u_k − u_ref) with r_k the PBVS
    interpolation; Q, R default to the tracker's weights (what the tracker would do to
    the PBVS references, without its finite horizon).
    """
    x0, xg, P, t_f, fe = _check_problem(cfg, x0, x_goal, target_world, t_f, f_ext)
    nlp = build_nlp(cfg, ipopt_options=ipopt_options)
    pbvs = interpolate(x0, xg, t_f, nlp.N, g=cfg.model.g)
    Q = cfg.tracker.Q if Q is None else Q
    R = cfg.tracker.R if R is None else R
    p = nlp.params(pbvs.x[:-1], P, t_f / nlp.N, fe, Q=Q, R=R, H=np.zeros(2))
    lbx, ubx = nlp.bounds(x0, xg)
    w0 = np.clip(nlp.pack_w(pbvs.x, pbvs.u), lbx, ubx)
    w, f, stats, dt = nlp.solve(w0, p, lbx, ubx)
    return _result(nlp, cfg, w, f, p, stats, dt, pbvs, xg, P)


def pixel_errors(cfg: Config, traj: Trajectory, target_world) -> np.ndarray:
    """(N+1, 2) projection of the target minus p_i at each node of ``traj``."""
    cam = Camera.from_config(cfg)
    return np.array([cam.project(x, target_world) for x in traj.x]) - np.asarray(
        cfg.planner.pixel_target)
