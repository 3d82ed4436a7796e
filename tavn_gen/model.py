"""The controller model of the paper, symbolically (CasADi SX): eq. 2, RK4, eq. 4.d.

This is the one place where the equations the controllers use are written down;
code generation exports these functions.  An independent NumPy version for the
regression tests lives in :mod:`tavn_gen.reference`.

    ṗ = v
    v̇ = R(φ,θ,ψ)(T e3 − T K_drag Rᵀ v) + f_ext + g,   K_drag = diag(K_D, K_D, 0)
    φ̇ = (k_φ φ_cmd − φ)/τ_φ,  θ̇ = (k_θ θ_cmd − θ)/τ_θ,  ψ̇ = ψ̇_cmd
"""
from __future__ import annotations

import casadi as ca
import numpy as np

from .config import NU, NX, Config


def rotation(roll, pitch, yaw):
    """R = Rz(yaw) Ry(pitch) Rx(roll), symbolic."""
    cr, sr = ca.cos(roll), ca.sin(roll)
    cp, sp = ca.cos(pitch), ca.sin(pitch)
    cy, sy = ca.cos(yaw), ca.sin(yaw)
    return ca.vertcat(
        ca.horzcat(cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr),
        ca.horzcat(sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr),
        ca.horzcat(-sp, cp * sr, cp * cr),
    )


def dynamics_expr(cfg: Config, x, u, f_ext):
    """ẋ of eq. 2 as an SX expression."""
    m = cfg.model
    v = x[6:9]
    R = rotation(x[3], x[4], x[5])
    T = u[3]
    v_body = R.T @ v
    drag_body = ca.vertcat(m.drag_kd * v_body[0], m.drag_kd * v_body[1], 0)
    thrust_body = ca.vertcat(0, 0, T) - T * drag_body
    vdot = R @ thrust_body + f_ext + ca.DM([0.0, 0.0, -m.g])
    return ca.vertcat(
        v,
        (m.k_roll * u[0] - x[3]) / m.tau_roll,
        (m.k_pitch * u[1] - x[4]) / m.tau_pitch,
        u[2],
        vdot,
    )


def symbols():
    return ca.SX.sym("x", NX), ca.SX.sym("u", NU), ca.SX.sym("f_ext", 3)


def dynamics(cfg: Config) -> ca.Function:
    """f(x, u, f_ext) -> ẋ."""
    x, u, f = symbols()
    return ca.Function("dynamics", [x, u, f], [dynamics_expr(cfg, x, u, f)],
                       ["x", "u", "f_ext"], ["xdot"])


def _rk4(cfg: Config, x, u, f_ext, h, substeps: int):
    """(x⁺, points): RK4 over one interval of length h in ``substeps`` equal substeps, and
    per substep the four points (y1..y4) where it evaluates ẋ."""
    dt = h / substeps
    points = []
    for _ in range(substeps):
        y1 = x
        k1 = dynamics_expr(cfg, y1, u, f_ext)
        y2 = x + dt / 2 * k1
        k2 = dynamics_expr(cfg, y2, u, f_ext)
        y3 = x + dt / 2 * k2
        k3 = dynamics_expr(cfg, y3, u, f_ext)
        y4 = x + dt * k3
        k4 = dynamics_expr(cfg, y4, u, f_ext)
        points.append((y1, y2, y3, y4))
        x = x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return x, points


def rk4_expr(cfg: Config, x, u, f_ext, h, substeps: int):
    """Explicit RK4 over one interval of length h with ``substeps`` equal substeps."""
    return _rk4(cfg, x, u, f_ext, h, substeps)[0]


def rk4_lagrangian_hessian(cfg: Config, x, u, f_ext, h, substeps: int, lam):
    """∇²_{(x,u)} λᵀRK4(x, u): the second-order adjoint of the RK4 sweep.

    RK4 combines its ẋ evaluations linearly, so the Hessian is exactly
    Σ_i S_iᵀ ∇²(μ_iᵀ f)(y_i, u) S_i over its evaluation points y_i, with S_i = ∂(y_i, u)/∂(x, u)
    and μ_i the adjoint of the i-th evaluation from the reverse sweep seeded with λ.  It
    equals ``ca.hessian(ca.dot(lam, rk4_expr(...)), z)`` at ~15 % less work in the
    generated C (the per-point Hessians are small: f is nonlinear in 7 of 13 inputs).
    """
    y, uu, mu = ca.SX.sym("y", NX), ca.SX.sym("u", NU), ca.SX.sym("mu", NX)
    fy = dynamics_expr(cfg, y, uu, f_ext)
    fjt = ca.Function("fjt", [y, uu, mu], [ca.mtimes(ca.jacobian(fy, y).T, mu)])
    w = ca.Function("w", [y, uu, mu], [ca.hessian(ca.dot(mu, fy), ca.vertcat(y, uu))[0]])
    _, points = _rk4(cfg, x, u, f_ext, h, substeps)
    dt = h / substeps
    z = ca.vertcat(x, u)
    H = ca.SX(NX + NU, NX + NU)
    xbar = lam
    for y1, y2, y3, y4 in reversed(points):
        kb4 = dt / 6 * xbar
        yb = fjt(y4, u, kb4)
        kb3 = dt / 3 * xbar + dt * yb
        xb = xbar + yb
        yb = fjt(y3, u, kb3)
        kb2 = dt / 3 * xbar + dt / 2 * yb
        xb = xb + yb
        yb = fjt(y2, u, kb2)
        kb1 = dt / 6 * xbar + dt / 2 * yb
        xb = xb + yb
        xbar = xb + fjt(y1, u, kb1)
        for yi, mi in ((y4, kb4), (y3, kb3), (y2, kb2), (y1, kb1)):
            S = ca.jacobian(ca.vertcat(yi, u), z)
            H = H + ca.mtimes([S.T, w(yi, u, mi), S])
    return H


def discrete_step(cfg: Config, substeps: int) -> ca.Function:
    """F(x, u, f_ext, h) -> x⁺, one RK4 interval of length h."""
    x, u, f = symbols()
    h = ca.SX.sym("h")
    return ca.Function("discrete_step", [x, u, f, h], [rk4_expr(cfg, x, u, f, h, substeps)],
                       ["x", "u", "f_ext", "h"], ["x_next"])


def stage_sensitivities(cfg: Config, substeps: int, h: float | None = None,
                        name: str = "stage") -> ca.Function:
    """(x, u, f_ext[, h]) -> (x⁺, A = ∂x⁺/∂x, B = ∂x⁺/∂u): one interval and its Jacobians.

    With ``h`` given it is fixed in the function (the tracker), else it is an input.
    """
    x, u, f = symbols()
    hs = ca.SX.sym("h")
    xn = rk4_expr(cfg, x, u, f, hs if h is None else float(h), substeps)
    ins, names = [x, u, f], ["x", "u", "f_ext"]
    if h is None:
        ins.append(hs)
        names.append("h")
    return ca.Function(name, ins, [xn, ca.jacobian(xn, x), ca.jacobian(xn, u)],
                       names, ["x_next", "A", "B"])


def camera_point_expr(cfg: Config, x, P_world):
    """The world point in the camera optical frame (eq. 4.d, before projection)."""
    c = cfg.camera
    R = rotation(x[3], x[4], x[5])
    R_bc = ca.DM(np.array(c.R_bc))
    return R_bc.T @ (R.T @ (P_world - x[0:3]) - ca.DM(list(c.p_cb)))


#: Beyond this angle from the optical axis (75°, far outside any image) the pinhole
#: projection of eq. 4.d is continued by a bounded curve (see :func:`projection_expr`).
PINHOLE_MAX_ANGLE = 75.0 * np.pi / 180.0
_DIRECTION_EPS = 1e-12   # regularises the image-plane direction at the back pole only


def pinhole_continuation(c0: float = float(np.cos(PINHOLE_MAX_ANGLE))) -> tuple:
    """(ρ0, ρ1, ρ2): tan θ as a function of c = cos θ, Taylor to second order at c0 in
    t = c0 − c: ρ(t) = ρ0 + ρ1 t + ½ ρ2 t², increasing and convex on t ∈ [0, 1 + c0]."""
    s0 = np.sqrt(1.0 - c0 * c0)
    return s0 / c0, 1.0 / (c0 * c0 * s0), 2.0 / (c0 ** 3 * s0) - 1.0 / (c0 * s0 ** 3)


def image_plane_expr(pc):
    """Normalised image coordinates (a, b) of the camera-frame point pc (eq. 4.d).

    Within PINHOLE_MAX_ANGLE of the optical axis this is the pinhole (X/Z, Y/Z) exactly.
    Beyond it, and for a target at or behind the image plane (Z <= 0), the radius tan θ
    is continued by its second-order Taylor polynomial in cos θ (C² at the seam), along
    the same image-plane direction (X, Y)/|(X, Y)|: the radius keeps growing with θ up to
    a finite value at θ = π (about 114 focal lengths), so the residual is smooth and
    bounded for any depth, and its gradient always turns the camera towards the target.
    """
    X, Y, Z = pc[0], pc[1], pc[2]
    n2 = X * X + Y * Y + Z * Z
    c = Z / ca.sqrt(n2)
    c0 = float(np.cos(PINHOLE_MAX_ANGLE))
    r0, r1, r2 = pinhole_continuation(c0)
    t = c0 - c
    rho = r0 + r1 * t + 0.5 * r2 * t * t
    m = ca.sqrt(X * X + Y * Y + _DIRECTION_EPS * n2)
    inside = c >= c0
    return (ca.if_else(inside, X / Z, X / m * rho), ca.if_else(inside, Y / Z, Y / m * rho))


def projection_expr(cfg: Config, x, P_world):
    """π(x, P) of eq. 4.d in pixels, with the bounded continuation of
    :func:`image_plane_expr` beyond PINHOLE_MAX_ANGLE (the one place for IPOPT and C)."""
    c = cfg.camera
    a, b = image_plane_expr(camera_point_expr(cfg, x, P_world))
    return ca.vertcat(c.fx * a + c.cx, c.fy * b + c.cy)


def projection(cfg: Config) -> ca.Function:
    """π(x, P_world) -> pixel (u, v)."""
    x = ca.SX.sym("x", NX)
    P = ca.SX.sym("P_world", 3)
    return ca.Function("projection", [x, P], [projection_expr(cfg, x, P)],
                       ["x", "P_world"], ["pixel"])


def image_residual(cfg: Config) -> ca.Function:
    """r(x, P_world, p_i) = H^½ (π(x, P) − p_i) and ∂r/∂x: ½ rᵀr is the ½ eᵀHe of eq. 4.c."""
    x = ca.SX.sym("x", NX)
    P = ca.SX.sym("P_world", 3)
    pi = ca.SX.sym("p_i", 2)
    sqrtH = ca.DM(np.sqrt(np.diag(cfg.H)))
    r = sqrtH * (projection_expr(cfg, x, P) - pi)
    return ca.Function("image_residual", [x, P, pi], [r, ca.jacobian(r, x)],
                       ["x", "P_world", "p_i"], ["r", "J"])


def _planner_stage(cfg: Config, substeps: int):
    """Symbols (x, u, f_ext, h, λ, P, p_i) of a planner stage function, with its image
    residual r = H^½(π(x, P) − p_i) and RK4 end x⁺."""
    x, u, f = symbols()
    h = ca.SX.sym("h")
    lam = ca.SX.sym("lam", NX)
    P = ca.SX.sym("P_world", 3)
    pi = ca.SX.sym("p_i", 2)
    r = ca.DM(np.sqrt(np.diag(cfg.H))) * (projection_expr(cfg, x, P) - pi)
    return x, u, f, h, lam, P, pi, r, rk4_expr(cfg, x, u, f, h, substeps)


def planner_gn_stage(cfg: Config, substeps: int) -> ca.Function:
    """(x, u, f_ext, h, P, p_i) -> (x⁺, A, B, r, J): one Gauss-Newton stage of the planner.

    :func:`stage_sensitivities` and :func:`image_residual` in one function, so the
    generated code computes the trigonometry of the attitude once for both.
    """
    x, u, f, h, _, P, pi, r, xn = _planner_stage(cfg, substeps)
    return ca.Function("planner_gn", [x, u, f, h, P, pi],
                       [xn, ca.jacobian(xn, x), ca.jacobian(xn, u), r, ca.jacobian(r, x)],
                       ["x", "u", "f_ext", "h", "P_world", "p_i"],
                       ["x_next", "A", "B", "r", "J"])


def planner_kkt_stage(cfg: Config, substeps: int) -> ca.Function:
    """(x, u, f_ext, h, λ, P, p_i) -> (x⁺, ∇λᵀRK4, Jᵀr, r): a stage's share of the NLP's
    KKT residual, by reverse-mode AD (half the work of the Jacobians A, B, J).

    ∇λᵀRK4 = (Aᵀλ, Bᵀλ) over (x, u) with λ the next node's multiplier; Jᵀr = ∂(½|r|²)/∂x.
    """
    x, u, f, h, lam, P, pi, r, xn = _planner_stage(cfg, substeps)
    return ca.Function("planner_kkt", [x, u, f, h, lam, P, pi],
                       [xn, ca.gradient(ca.dot(lam, xn), ca.vertcat(x, u)),
                        ca.gradient(0.5 * ca.sumsqr(r), x), r],
                       ["x", "u", "f_ext", "h", "lam", "P_world", "p_i"],
                       ["x_next", "g_dyn", "g_img", "r"])


def newton_hessian_substeps(substeps: int) -> int:
    """RK4 substeps of the Lagrangian Hessian in the planner's Newton phase: half the
    model's (at least one).  The Hessian of λᵀRK4 changes by O((h/substeps)⁴) relative,
    ~1e-4 at the paper's h, so the Newton steps keep their convergence (same iteration
    counts on the bench and random problems) at ~40 % less work per stage; x⁺, A, B and
    every gradient stay those of the full model, so the converged point is the NLP's."""
    return max(1, int(substeps) // 2)


def planner_newton_stage(cfg: Config, substeps: int, hessian_substeps: int | None = None
                         ) -> ca.Function:
    """(x, u, f_ext, h, λ, P, p_i) -> (x⁺, A, B, Hxx, Hux, Huu, r, J): one Newton stage.

    Everything the Newton SQP phase needs at one node in one function, so the generated
    code shares the RK4 intermediates and the trigonometry between the sensitivities (as
    :func:`stage_sensitivities`), the Hessian of the stage's Lagrangian λᵀRK4(x, u) +
    ½|r(x)|² (λ: the multiplier of the next node's continuity constraint; its dynamics
    part with ``hessian_substeps``, default :func:`newton_hessian_substeps`) and the image
    residual with its Jacobian (as :func:`image_residual`).
    """
    hs = newton_hessian_substeps(substeps) if hessian_substeps is None else int(hessian_substeps)
    x, u, f, h, lam, P, pi, r, xn = _planner_stage(cfg, substeps)
    Hz = rk4_lagrangian_hessian(cfg, x, u, f, h, hs, lam) + ca.diagcat(
        ca.hessian(0.5 * ca.sumsqr(r), x)[0], ca.SX(NU, NU))
    return ca.Function("planner_newton", [x, u, f, h, lam, P, pi],
                       [xn, ca.jacobian(xn, x), ca.jacobian(xn, u),
                        Hz[:NX, :NX], Hz[NX:, :NX], Hz[NX:, NX:], r, ca.jacobian(r, x)],
                       ["x", "u", "f_ext", "h", "lam", "P_world", "p_i"],
                       ["x_next", "A", "B", "Hxx", "Hux", "Huu", "r", "J"])


def tracker_image(cfg: Config) -> ca.Function:
    """(x, P_world, p_i) -> (r, J, depth): the planner's image residual (:func:`image_residual`,
    r = H^½(π(x, P) − p_i), J = ∂r/∂x) and the target's depth in the optical frame, for
    the perception-aware tracker's stage cost w·½ rᵀr (w = ``tracker.image_weight``)."""
    x = ca.SX.sym("x", NX)
    P = ca.SX.sym("P_world", 3)
    pi = ca.SX.sym("p_i", 2)
    r, J = image_residual(cfg)(x, P, pi)
    depth = camera_point_expr(cfg, x, P)[2]
    return ca.Function("tracker_image", [x, P, pi], [r, J, depth],
                       ["x", "P_world", "p_i"], ["r", "J", "depth"])
