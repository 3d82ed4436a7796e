"""CasADi model (tavn_gen.model) against independent references: NumPy, SymPy, OpenCV."""
import casadi as ca
import cv2
import numpy as np
import pytest
import sympy as sp

from tavn_gen import model, reference
from tavn_gen.camera import Camera

N_CASES = 1000


def _rel(a, b):
    a, b = np.asarray(a, float), np.asarray(b, float)
    return np.max(np.abs(a - b)) / max(1.0, np.max(np.abs(b)))


def _random_case(rng):
    x = np.concatenate([rng.uniform(-30, 30, 3), rng.uniform(-0.6, 0.6, 2),
                        rng.uniform(-np.pi, np.pi, 1), rng.uniform(-6, 6, 3)])
    u = np.array([rng.uniform(-0.436, 0.436), rng.uniform(-0.436, 0.436),
                  rng.uniform(-1.5, 1.5), rng.uniform(5, 20)])
    f = rng.uniform(-3, 3, 3)
    return x, u, f


@pytest.fixture(scope="module")
def sympy_model(cfg):
    """Eq. 2 derived symbolically with SymPy; Jacobians by symbolic differentiation."""
    m = cfg.model
    xs = sp.symbols("px py pz phi theta psi vx vy vz", real=True)
    us = sp.symbols("phic thetac psidc T", real=True)
    fs = sp.symbols("fx fy fz", real=True)
    phi, th, psi = xs[3], xs[4], xs[5]
    Rz = sp.Matrix([[sp.cos(psi), -sp.sin(psi), 0], [sp.sin(psi), sp.cos(psi), 0], [0, 0, 1]])
    Ry = sp.Matrix([[sp.cos(th), 0, sp.sin(th)], [0, 1, 0], [-sp.sin(th), 0, sp.cos(th)]])
    Rx = sp.Matrix([[1, 0, 0], [0, sp.cos(phi), -sp.sin(phi)], [0, sp.sin(phi), sp.cos(phi)]])
    R = Rz * Ry * Rx
    v = sp.Matrix(xs[6:9])
    T = us[3]
    K = sp.diag(m.drag_kd, m.drag_kd, 0)
    acc = R * (T * sp.Matrix([0, 0, 1]) - T * K * R.T * v) + sp.Matrix(fs) + sp.Matrix([0, 0, -m.g])
    f = sp.Matrix([*v, (m.k_roll * us[0] - phi) / m.tau_roll,
                   (m.k_pitch * us[1] - th) / m.tau_pitch, us[2], *acc])
    args = (*xs, *us, *fs)
    fn = sp.lambdify(args, f, "numpy")
    Ax = sp.lambdify(args, f.jacobian(sp.Matrix(xs)), "numpy")
    Bu = sp.lambdify(args, f.jacobian(sp.Matrix(us)), "numpy")
    call = lambda g, x, u, fe: np.array(g(*x, *u, *fe), dtype=float)
    return (lambda x, u, fe: call(fn, x, u, fe).ravel(),
            lambda x, u, fe: call(Ax, x, u, fe), lambda x, u, fe: call(Bu, x, u, fe))


def test_dynamics_casadi_numpy_sympy(cfg, rng, sympy_model):
    fs, Ax, Bu = sympy_model
    x, u, f = ca.SX.sym("x", 9), ca.SX.sym("u", 4), ca.SX.sym("f", 3)
    xd = model.dynamics_expr(cfg, x, u, f)
    F = ca.Function("F", [x, u, f], [xd, ca.jacobian(xd, x), ca.jacobian(xd, u)])
    worst = 0.0
    for _ in range(N_CASES):
        xv, uv, fv = _random_case(rng)
        d, A, B = (np.array(o) for o in F(xv, uv, fv))
        worst = max(worst, _rel(d.ravel(), reference.dynamics(cfg, xv, uv, fv)),
                    _rel(d.ravel(), fs(xv, uv, fv)), _rel(A, Ax(xv, uv, fv)), _rel(B, Bu(xv, uv, fv)))
    assert worst <= 1e-12


def _rk4_with_sensitivities(cfg, sympy_model, x, u, f, h, substeps):
    """RK4 and its exact Jacobians by the chain rule through the SymPy Jacobians."""
    fs, Ax, Bu = sympy_model
    dt = h / substeps
    Sx, Su = np.eye(9), np.zeros((9, 4))
    for _ in range(substeps):
        def stage(xs, dxs, dus):
            A, B = Ax(xs, u, f), Bu(xs, u, f)
            return fs(xs, u, f), A @ dxs, A @ dus + B
        k1, k1x, k1u = stage(x, Sx, Su)
        k2, k2x, k2u = stage(x + dt / 2 * k1, Sx + dt / 2 * k1x, Su + dt / 2 * k1u)
        k3, k3x, k3u = stage(x + dt / 2 * k2, Sx + dt / 2 * k2x, Su + dt / 2 * k2u)
        k4, k4x, k4u = stage(x + dt * k3, Sx + dt * k3x, Su + dt * k3u)
        x = x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        Sx = Sx + dt / 6 * (k1x + 2 * k2x + 2 * k3x + k4x)
        Su = Su + dt / 6 * (k1u + 2 * k2u + 2 * k3u + k4u)
    return x, Sx, Su


@pytest.mark.parametrize("h,substeps", [(0.1, 2), (0.12, 3)])
def test_rk4_and_sensitivities(cfg, rng, sympy_model, h, substeps):
    F = model.stage_sensitivities(cfg, substeps, h)
    Fh = model.stage_sensitivities(cfg, substeps)
    worst = 0.0
    for _ in range(N_CASES):
        xv, uv, fv = _random_case(rng)
        xn, A, B = (np.array(o) for o in F(xv, uv, fv))
        xr, Ar, Br = _rk4_with_sensitivities(cfg, sympy_model, xv, uv, fv, h, substeps)
        xh = np.array(Fh(xv, uv, fv, h)[0]).ravel()
        worst = max(worst, _rel(xn.ravel(), reference.rk4(cfg, xv, uv, fv, h, substeps)),
                    _rel(xn.ravel(), xr), _rel(A, Ar), _rel(B, Br), _rel(xh, xr))
    assert worst <= 1e-12


def test_rk4_jacobian_central_differences(cfg, rng):
    F = model.stage_sensitivities(cfg, 2, 0.1)
    for _ in range(20):
        xv, uv, fv = _random_case(rng)
        _, A, B = (np.array(o) for o in F(xv, uv, fv))
        An, Bn = reference.rk4_jacobians(cfg, xv, uv, fv, 0.1, 2)
        assert _rel(A, An) < 1e-7 and _rel(B, Bn) < 1e-7


def _random_view(rng, cam):
    x = np.concatenate([rng.uniform(-20, 20, 3), rng.uniform(-0.5, 0.5, 2),
                        rng.uniform(-np.pi, np.pi, 1), np.zeros(3)])
    R_IC, t_IC = cam.camera_pose(x)
    Pc = np.array([rng.uniform(-3, 3), rng.uniform(-2, 2), rng.uniform(1, 20)])
    return x, t_IC + R_IC @ Pc


def test_projection_matches_opencv_and_numpy(cfg, rng):
    cam = Camera.from_config(cfg)
    proj = model.projection(cfg)
    res = model.image_residual(cfg)
    p_i = np.array(cfg.planner.pixel_target)
    sqrtH = np.sqrt(np.diag(cfg.H))
    worst = 0.0
    for _ in range(N_CASES):
        x, P = _random_view(rng, cam)
        pix = np.array(proj(x, P)).ravel()
        # OpenCV: world -> camera with rvec/tvec of T_CI, then the pinhole with K.
        R_IC, t_IC = cam.camera_pose(x)
        rvec, _ = cv2.Rodrigues(R_IC.T)
        tvec = -R_IC.T @ t_IC
        ocv, _ = cv2.projectPoints(P.reshape(1, 1, 3), rvec, tvec, cam.K, np.zeros(5))
        worst = max(worst, _rel(pix, ocv.ravel()), _rel(pix, cam.project(x, P)))
        r, J = (np.array(o) for o in res(x, P, p_i))
        assert np.allclose(r.ravel(), sqrtH * (cam.project(x, P) - p_i), rtol=1e-12, atol=1e-9)
        assert np.allclose(r.ravel(), reference.image_residual(cfg, x, P, p_i), rtol=1e-12, atol=1e-9)
    assert worst <= 1e-10  # OpenCV computes in its own order; agreement to rounding


def test_residual_jacobian_central_differences(cfg, rng):
    cam = Camera.from_config(cfg)
    res = model.image_residual(cfg)
    p_i = np.array(cfg.planner.pixel_target)
    for _ in range(50):
        x, P = _random_view(rng, cam)
        _, J = (np.array(o) for o in res(x, P, p_i))
        Jn = np.empty((2, 9))
        for i in range(9):
            d = np.zeros(9)
            d[i] = 1e-6
            Jn[:, i] = (reference.image_residual(cfg, x + d, P, p_i)
                        - reference.image_residual(cfg, x - d, P, p_i)) / 2e-6
        assert _rel(J, Jn) < 1e-6


def _view_at_angle(rng, cam, theta_deg):
    """A state and a world point seen theta_deg off the optical axis at 2-15 m."""
    x = np.concatenate([rng.uniform(-10, 10, 3), rng.uniform(-0.4, 0.4, 2),
                        rng.uniform(-np.pi, np.pi, 1), np.zeros(3)])
    th, az, d = np.deg2rad(theta_deg), rng.uniform(-np.pi, np.pi), rng.uniform(2, 15)
    Pc = d * np.array([np.sin(th) * np.cos(az), np.sin(th) * np.sin(az), np.cos(th)])
    R_IC, t_IC = cam.camera_pose(x)
    return x, t_IC + R_IC @ Pc


def test_residual_beyond_the_pinhole_is_bounded_smooth_and_monotone(cfg, rng):
    """Behind the camera and far off axis the residual is finite, equal to the NumPy form,
    C¹ at the 75° seam (value and Jacobian), and its norm grows with the angle to the
    back pole, so its gradient turns the camera towards the target."""
    cam = Camera.from_config(cfg)
    res = model.image_residual(cfg)
    p_i = np.array([376.0, 240.0])   # the principal point: |r| is radial
    bound = np.sqrt(np.diag(cfg.H)).max() * cfg.camera.fx * 115.0
    for _ in range(200):
        theta = rng.uniform(75.0, 179.9)
        x, P = _view_at_angle(rng, cam, theta)
        r, J = (np.array(o) for o in res(x, P, p_i))
        assert np.all(np.isfinite(r)) and np.all(np.isfinite(J))
        assert np.abs(r).max() <= bound
        # the model regularises the image-plane direction by 1e-12 n² (relative 5e-13 / sin²θ)
        assert np.allclose(r.ravel(), reference.image_residual(cfg, x, P, p_i), rtol=1e-7, atol=1e-6)
        Jn = np.column_stack([(reference.image_residual(cfg, x + d, P, p_i)
                               - reference.image_residual(cfg, x - d, P, p_i)) / 2e-6
                              for d in np.eye(9) * 1e-6])
        assert _rel(J, Jn) < 1e-5
    # exactly behind the camera (depth < 0 on the optical axis): finite, the bound's value
    x, P = _view_at_angle(rng, cam, 180.0)
    r, J = (np.array(o) for o in res(x, P, p_i))
    assert np.all(np.isfinite(r)) and np.all(np.isfinite(J))
    # monotone in the angle along one azimuth
    x, _ = _view_at_angle(rng, cam, 0.0)
    R_IC, t_IC = cam.camera_pose(x)
    norms = []
    for th in np.deg2rad(np.linspace(1.0, 179.0, 400)):
        P = t_IC + R_IC @ (5.0 * np.array([np.sin(th) * 0.6, np.sin(th) * 0.8, np.cos(th)]))
        norms.append(np.linalg.norm(np.array(res(x, P, p_i)[0]).ravel() / np.sqrt(np.diag(cfg.H))))
    assert np.all(np.diff(norms) > 0)
    # at the seam: the jumps of r and J across 75° ± δ shrink in proportion to δ (C² seam)
    jumps = []
    for dlt in (1e-3, 1e-4):
        out = []
        for side in (75.0 - dlt, 75.0 + dlt):
            xs, Ps = _view_at_angle(np.random.default_rng(5), cam, side)
            out.append([np.array(o) for o in res(xs, Ps, p_i)])
        jumps.append((np.abs(out[1][0] - out[0][0]).max(), np.abs(out[1][1] - out[0][1]).max()))
    for i in (0, 1):
        assert jumps[1][i] == pytest.approx(jumps[0][i] / 10.0, rel=0.05)


def test_drag_is_rotated_back(cfg):
    """At yaw 90°, a body-frame drag along -x_B must act along -y_I (docs/design.md §2 note)."""
    x = np.array([0, 0, 0, 0, 0, np.pi / 2, 0, 3.0, 0])
    u = np.array([0, 0, 0, cfg.model.g])
    acc = reference.dynamics(cfg, x, u, np.zeros(3))[6:]
    assert acc[1] == pytest.approx(-cfg.model.g * cfg.model.drag_kd * 3.0, rel=1e-12)
    assert abs(acc[0]) < 1e-12
