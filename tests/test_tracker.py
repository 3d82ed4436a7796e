"""The generated RTI tracker: IPOPT optimality, bounds, input checks, closed loop, yaw wrap."""
import ctypes

import casadi as ca
import numpy as np
import pytest

from tavn_gen import binding, codegen, reference
from tavn_gen.config import load_config
from tavn_gen.rotations import wrap_angle

pytestmark = pytest.mark.compiler


def ocp_from_manifest(man):
    """The tracker's OCP (paper eq. 5) written independently from the manifest's numbers."""
    m, t = man["model"], man["tracker"]
    N, dt, ns = t["N"], t["dt"], t["rk4_substeps"]
    Q, R, P = (np.array(t[k]) for k in ("Q", "R", "P"))

    def f(x, u, fe):
        ph, th, ps = x[3], x[4], x[5]
        Rz = ca.vertcat(ca.horzcat(ca.cos(ps), -ca.sin(ps), 0), ca.horzcat(ca.sin(ps), ca.cos(ps), 0),
                        ca.horzcat(0, 0, 1))
        Ry = ca.vertcat(ca.horzcat(ca.cos(th), 0, ca.sin(th)), ca.horzcat(0, 1, 0),
                        ca.horzcat(-ca.sin(th), 0, ca.cos(th)))
        Rx = ca.vertcat(ca.horzcat(1, 0, 0), ca.horzcat(0, ca.cos(ph), -ca.sin(ph)),
                        ca.horzcat(0, ca.sin(ph), ca.cos(ph)))
        Rm = Rz @ Ry @ Rx
        T = u[3]
        vb = Rm.T @ x[6:9]
        acc = Rm @ ca.vertcat(-T * m["drag_kd"] * vb[0], -T * m["drag_kd"] * vb[1], T) + fe \
            + ca.vertcat(0, 0, -m["g"])
        return ca.vertcat(x[6:9], (m["k_roll"] * u[0] - ph) / m["tau_roll"],
                          (m["k_pitch"] * u[1] - th) / m["tau_pitch"], u[2], acc)

    def F(x, u, fe):
        h = dt / ns
        for _ in range(ns):
            k1 = f(x, u, fe)
            k2 = f(x + h / 2 * k1, u, fe)
            k3 = f(x + h / 2 * k2, u, fe)
            k4 = f(x + h * k3, u, fe)
            x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        return x

    opti = ca.Opti()
    X, U = opti.variable(9, N + 1), opti.variable(4, N)
    x0, Xr, Ur, fe = opti.parameter(9), opti.parameter(9, N + 1), opti.parameter(4, N), opti.parameter(3)
    J = 0
    for k in range(N):
        J += ca.sumsqr(np.sqrt(Q) * (X[:, k] - Xr[:, k])) + ca.sumsqr(np.sqrt(R) * (U[:, k] - Ur[:, k]))
        opti.subject_to(X[:, k + 1] == F(X[:, k], U[:, k], fe))
        opti.subject_to(opti.bounded(np.array(t["u_min"]), U[:, k], np.array(t["u_max"])))
    J += ca.sumsqr(np.sqrt(P) * (X[:, N] - Xr[:, N]))
    opti.subject_to(X[:, 0] == x0)
    opti.minimize(J)
    opti.solver("ipopt", {"print_time": False},
                {"print_level": 0, "sb": "yes", "tol": 1e-12, "max_iter": 1000})
    return dict(opti=opti, X=X, U=U, x0=x0, Xr=Xr, Ur=Ur, fe=fe, F=F, f=f)


def random_case(rng, big):
    x0 = np.concatenate([rng.uniform(-1, 1, 3) * (2.0 if big else 1.0), rng.uniform(-0.2, 0.2, 2),
                         rng.uniform(-0.5, 0.5, 1), rng.uniform(-1, 1, 3) * (1.0 if big else 0.5)])
    xr = np.zeros(9)
    xr[:3] = rng.uniform(-1, 1, 3) * (2.0 if big else 1.0)
    xr[5] = rng.uniform(-0.5, 0.5)
    fe = rng.uniform(-0.5, 0.5, 3)
    return x0, xr, fe


def test_model_in_test_ocp_matches_reference(lib):
    """The test's own OCP dynamics equal the NumPy reference (independent derivations)."""
    o = ocp_from_manifest(lib.manifest)
    cfg = load_config("neo")
    rng = np.random.default_rng(3)
    x, u, fe = ca.SX.sym("x", 9), ca.SX.sym("u", 4), ca.SX.sym("f", 3)
    F = ca.Function("F", [x, u, fe], [o["F"](x, u, fe)])
    for _ in range(5):
        xv = rng.normal(size=9)
        uv = np.array([0.2, -0.1, 0.5, 11.0]) + 0.1 * rng.normal(size=4)
        fv = rng.normal(size=3)
        assert np.abs(np.array(F(xv, uv, fv)).ravel()
                      - reference.rk4(cfg, xv, uv, fv, cfg.tracker.dt, cfg.tracker.rk4_substeps)).max() < 1e-12


def test_repeated_step_converges_to_ipopt(lib):
    """Repeated step with fixed x0 is full-step Gauss-Newton SQP: it reaches IPOPT's solution."""
    o = ocp_from_manifest(lib.manifest)
    N = lib.manifest["tracker"]["N"]
    u_min, u_max = np.array(lib.manifest["tracker"]["u_min"]), np.array(lib.manifest["tracker"]["u_max"])
    hover = np.array([0, 0, 0, lib.manifest["model"]["g"]])
    rng = np.random.default_rng(2024)
    n_active = 0
    for case in range(22):
        x0, xr, fe = random_case(rng, big=case % 2 == 0)
        Xr = np.tile(xr, (N + 1, 1))
        Ur = np.tile(hover, (N, 1))
        t = binding.Tracker(lib)
        t.set_references(Xr, Ur)
        t.set_disturbance(fe)
        for k in range(N + 1):      # the same initial guess as IPOPT's below
            t.set_guess(k, x0, hover if k < N else None)
        for it in range(200):
            s, u0 = t.step_status(x0)
            assert s in (0, binding.QP_MAX_ITER)
            X, U = t.solution()
            assert np.all(U >= u_min) and np.all(U <= u_max)
            if it > 5 and s == 0:
                X2, U2 = X, U
                if it > 6 and np.abs(X2 - Xprev).max() < 1e-11 and np.abs(U2 - Uprev).max() < 1e-11:
                    break
            Xprev, Uprev = X, U
        opti = o["opti"]
        opti.set_value(o["x0"], x0)
        opti.set_value(o["Xr"], Xr.T)
        opti.set_value(o["Ur"], Ur.T)
        opti.set_value(o["fe"], fe)
        opti.set_initial(o["X"], np.tile(x0, (N + 1, 1)).T)
        opti.set_initial(o["U"], Ur.T)
        sol = opti.solve()
        Xi, Ui = np.array(sol.value(o["X"])).T, np.array(sol.value(o["U"])).T
        assert np.abs(X - Xi).max() <= 1e-6, case
        assert np.abs(U - Ui).max() <= 1e-6, case
        n_active += int(np.sum(np.isclose(U, u_min, atol=1e-9) | np.isclose(U, u_max, atol=1e-9)) > 0)
    assert n_active >= 5   # several cases have active bounds at the solution


def test_repeated_step_converges_on_large_steps(lib):
    """Steps of 2-8 m with saturated inputs: repeated step at a fixed x0 (the merit line
    search of tavn_tracker.h) converges, to an objective no higher than IPOPT's on the OCP
    rebuilt from the manifest, and to IPOPT's point where the objectives agree.  (On 80
    such cases, seeds 11-14, one of seed 11 converged to another local optimum 0.23 %
    higher; without the line search 7 of the 80 cycled or crawled.)  The step is halved
    only when the full step fails the merit test or reverses the previous step."""
    o = ocp_from_manifest(lib.manifest)
    man = lib.manifest["tracker"]
    N = man["N"]
    Q, R, P = (np.array(man[k]) for k in ("Q", "R", "P"))
    u_min, u_max = np.array(man["u_min"]), np.array(man["u_max"])
    hover = np.array([0, 0, 0, lib.manifest["model"]["g"]])
    rng = np.random.default_rng(13)
    n_sat = n_backtracked = 0
    for case in range(20):
        d = rng.normal(size=3)
        d *= rng.uniform(2, 8) / np.linalg.norm(d)
        x0 = np.concatenate([d, rng.uniform(-0.2, 0.2, 2), rng.uniform(-1, 1, 1),
                             rng.uniform(-2, 2, 3)])
        xr = np.zeros(9)
        xr[5] = rng.uniform(-0.5, 0.5)
        fe = rng.uniform(-0.5, 0.5, 3)
        Xr, Ur = np.tile(xr, (N + 1, 1)), np.tile(hover, (N, 1))
        t = binding.Tracker(lib)
        t.set_references(Xr, Ur)
        t.set_disturbance(fe)
        for k in range(N + 1):
            t.set_guess(k, x0, hover if k < N else None)
        conv = False
        Xp = Up = None
        for it in range(1000):
            s, _ = t.step_status(x0)
            assert s == 0
            n_backtracked += t.backtracks > 0
            X, U = t.solution()
            # 1e-5: on a few cases a chatter of ~1e-6 between iterations remains at the
            # optimum (the merit changes at rounding level there)
            if Xp is not None and np.abs(X - Xp).max() < 1e-5 and np.abs(U - Up).max() < 1e-5:
                conv = True
                break
            Xp, Up = X, U
        assert conv, case
        # at the converged point the dynamics hold (NumPy-free check: the OCP's own RK4)
        Fx = np.array([np.array(o["F"](X[k], U[k], fe)).ravel() for k in range(N)])
        assert np.abs(Fx - X[1:]).max() <= 1e-6
        opti = o["opti"]
        opti.set_value(o["x0"], x0)
        opti.set_value(o["Xr"], Xr.T)
        opti.set_value(o["Ur"], Ur.T)
        opti.set_value(o["fe"], fe)
        opti.set_initial(o["X"], np.tile(x0, (N + 1, 1)).T)
        opti.set_initial(o["U"], Ur.T)
        sol = opti.solve()
        f_ip = float(sol.value(opti.f))
        e = X - Xr
        e[:, 5] = wrap_angle(e[:, 5])
        f_c = sum(Q @ e[k] ** 2 + R @ (U[k] - Ur[k]) ** 2 for k in range(N)) + P @ e[N] ** 2
        assert f_c <= f_ip * (1 + 1e-7), (case, f_c, f_ip)
        if abs(f_c - f_ip) <= 1e-7 * f_ip:
            assert np.abs(X - np.array(sol.value(o["X"])).T).max() <= 1e-4, case
            assert np.abs(U - np.array(sol.value(o["U"])).T).max() <= 1e-4, case
        n_sat += int(np.any(np.isclose(U, u_min) | np.isclose(U, u_max)))
    assert n_sat >= 15          # saturated inputs in most cases
    assert n_backtracked >= 1   # the line search was needed somewhere


def _hover_flight(lib, x_goal, T=10.0, yaw_wrap=False, x0=None):
    cfg = load_config("neo")
    t = binding.Tracker(lib)
    N = t.N
    x = np.zeros(9) if x0 is None else np.array(x0, float)
    hover = np.array([0, 0, 0, cfg.model.g])
    for k in range(N + 1):
        t.set_reference(k, x_goal, hover if k < N else None)
    hist = []
    n_limit = 0
    for i in range(int(T / 0.01)):
        meas = x.copy()
        if yaw_wrap:
            meas[5] = wrap_angle(meas[5])
        s, u = t.step_status(meas)
        assert s in (0, binding.QP_MAX_ITER)    # on the limit: the previous plan's input
        n_limit += s != 0
        assert np.all(u >= cfg.u_min) and np.all(u <= cfg.u_max)
        x = reference.rk4(cfg, x, u, np.zeros(3), 0.01, 1)
        hist.append(x.copy())
    assert n_limit <= 0.02 * len(hist)
    return np.array(hist)


def test_closed_loop_hover_to_point(lib):
    goal = np.zeros(9)
    goal[0] = 5.0
    goal[5] = np.pi / 2
    h = _hover_flight(lib, goal, T=10.0)
    assert np.linalg.norm(h[-1, :3] - goal[:3]) < 0.05
    assert abs(wrap_angle(h[-1, 5] - goal[5])) < 0.02
    assert np.all(np.linalg.norm(h[-200:, :3] - goal[:3], axis=1) < 0.05)  # settled for 2 s


def test_yaw_reference_across_pi(lib):
    """Vehicle at yaw 3.0, reference -3.0: the short way (+0.28 rad) through +pi, with wrapped measurements."""
    x0 = np.zeros(9)
    x0[5] = 3.0
    goal = np.zeros(9)
    goal[5] = -3.0
    h = _hover_flight(lib, goal, T=4.0, yaw_wrap=True, x0=x0)
    assert abs(wrap_angle(h[-1, 5] - goal[5])) < 0.01
    assert h[:, 5].min() > 2.9 and h[:, 5].max() < 2 * np.pi - 2.9   # never turned the long way
    assert np.linalg.norm(h[-1, :3]) < 0.05


def _safe(u, lib):
    t = lib.manifest["tracker"]
    return np.all(np.isfinite(u)) and np.all(u >= t["u_min"]) and np.all(u <= t["u_max"])


def test_nonfinite_inputs_and_api_errors(lib):
    t = binding.Tracker(lib)
    x = np.zeros(9)
    u_ok = t.step(x)
    for bad in (np.nan, np.inf, -np.inf):
        xb = x.copy()
        xb[4] = bad
        s, u = t.step_status(xb)
        assert s == binding.ERR_NONFINITE_INPUT and _safe(u, lib)
        assert np.array_equal(u, u_ok)          # the plan's first input
        with pytest.raises(binding.TrackerError) as e:
            t.set_reference(3, xb, np.zeros(4))
        assert e.value.status == binding.ERR_NONFINITE_INPUT and "non-finite" in str(e.value)
        with pytest.raises(binding.TrackerError):
            t.set_reference(3, x, np.array([0, 0, bad, 9.81]))
        with pytest.raises(binding.TrackerError):
            t.set_disturbance([0, bad, 0])
    s, u = t.step_status(np.full(9, 1e9))
    assert s == binding.ERR_INPUT_RANGE and _safe(u, lib)
    for k in (-1, t.N + 1):
        with pytest.raises(binding.TrackerError) as e:
            t.set_reference(k, x, np.zeros(4))
        assert e.value.status == binding.ERR_RANGE
        with pytest.raises(binding.TrackerError):
            t.get_solution(k)
    t.set_reference(t.N, x)                     # u_ref may be NULL at k = N
    with pytest.raises(binding.TrackerError) as e:
        t.set_reference(0, x)                   # but not before
    assert e.value.status == binding.ERR_NULL
    D = ctypes.POINTER(ctypes.c_double)
    u = np.full(4, np.nan)
    xp = x.ctypes.data_as(D)
    assert t.call_raw("step", t.handle, None, u.ctypes.data_as(D)) == binding.ERR_NULL
    assert _safe(u, lib)
    u[:] = np.nan
    assert t.call_raw("step", None, xp, u.ctypes.data_as(D)) == binding.ERR_NULL
    assert _safe(u, lib) and u[3] == pytest.approx(9.81) and np.all(u[:3] == 0)
    assert t.call_raw("step", t.handle, xp, None) == binding.ERR_NULL
    assert t.call_raw("set_disturbance", t.handle, None) == binding.ERR_NULL
    assert t.call_raw("preparation", None) == binding.ERR_NULL
    zero = (ctypes.c_double * (t.sizeof // 8 + 1))()
    u[:] = np.nan
    assert t.call_raw("step", ctypes.cast(zero, ctypes.c_void_p), xp,
                      u.ctypes.data_as(D)) == binding.ERR_NOT_INITIALIZED
    assert _safe(u, lib)
    # after all this the tracker still works
    assert _safe(t.step(x), lib)


def test_status_strings_distinct(lib):
    codes = [0, 1, 2, 3, 4, 5, -1, -2, -3, -4, -5, -6]
    strings = [lib.status_string(c) for c in codes]
    assert len(set(strings)) == len(codes)
    assert lib.status_string(12345) == "unknown status"


def test_split_equals_step_and_is_deterministic(lib):
    rng = np.random.default_rng(5)
    a, b = binding.Tracker(lib), binding.Tracker(lib)
    xr = np.zeros(9)
    xr[:3] = [2, -1, 1]
    for t in (a, b):
        for k in range(t.N + 1):
            t.set_reference(k, xr, [0, 0, 0, 9.81] if k < t.N else None)
    x = np.zeros(9)
    for i in range(30):
        x = x + 0.01 * rng.normal(size=9)
        ua = a.step(x)
        b.preparation()
        ub = b.feedback(x)
        assert np.array_equal(ua, ub)   # bit-identical
    Xa, Ua = a.solution()
    Xb, Ub = b.solution()
    assert np.array_equal(Xa, Xb) and np.array_equal(Ua, Ub)


def test_reference_change_after_preparation_is_used(lib):
    a, b = binding.Tracker(lib), binding.Tracker(lib)
    x = np.zeros(9)
    xr = np.zeros(9)
    xr[0] = 1.0
    a.preparation()
    for t in (a, b):
        t.set_reference(5, xr, [0, 0, 0, 9.81])
    assert np.array_equal(a.feedback(x), b.step(x))


def test_shift_moves_warm_start(lib):
    t = binding.Tracker(lib)
    xr = np.zeros(9)
    xr[:3] = [3, 2, 1]
    for k in range(t.N + 1):
        t.set_reference(k, xr, [0, 0, 0, 9.81] if k < t.N else None)
    for _ in range(5):
        t.step(np.zeros(9))
    X, U = t.solution()
    t.shift()
    X2, U2 = t.solution()
    assert np.array_equal(X2[:-1], X[1:]) and np.array_equal(U2[:-1], U[1:])
    assert np.array_equal(U2[-1], U[-1])


def test_struct_is_caller_owned(lib):
    t = binding.Tracker(lib)
    assert t.sizeof == lib.fn("tracker_sizeof")() and t.sizeof > 0


def test_structured_qp_equals_dense_qp(lib):
    """The QP with the tracker's A, B structure declared gives the dense path's solution."""
    A_nz, B_nz = (np.array(m, bool) for m in codegen.tracker_structure(load_config("neo")))
    A_nz, B_nz = A_nz.reshape(9, 9, order="F"), B_nz.reshape(9, 4, order="F")
    assert A_nz.sum() < 81 and B_nz.sum() < 36   # the structure is worth exploiting
    rng = np.random.default_rng(11)
    N = 12
    sols = []
    for structured in (False, True):
        qp = binding.QP(lib, N, max_iter=50)
        if structured:
            qp.set_structure(A_nz, B_nz)
        rng = np.random.default_rng(11)
        for k in range(N + 1):
            M = rng.normal(size=(9, 9))
            W = rng.normal(size=(4, 4))
            A = np.where(A_nz, np.eye(9) + 0.1 * rng.normal(size=(9, 9)), 0.0)
            B = np.where(B_nz, rng.normal(size=(9, 4)), 0.0)
            qp.set_stage(k, Q=M @ M.T / 9, q=rng.normal(size=9), R=W @ W.T / 4 + 0.5 * np.eye(4),
                         r=rng.normal(size=4), A=A, B=B, b=0.1 * rng.normal(size=9),
                         lb=-0.3 * np.ones(4), ub=0.3 * np.ones(4))
        assert qp.solve(rng.normal(size=9)) == 0
        sols.append(qp.solution())
    d, s = sols
    assert np.array_equal(d["act"], s["act"]) and np.abs(d["act"]).sum() > 0
    for key in ("dx", "du", "lam", "g"):
        assert np.abs(d[key] - s[key]).max() <= 1e-12 * (1.0 + np.abs(d[key]).max())


@pytest.mark.compiler
def test_qp_iteration_limit_sends_the_previous_plan(tmp_path_factory):
    """With one active-set iteration allowed, a far reference hits the limit: the command
    is the previous plan's first input (finite, in bounds), and the plan is kept."""
    from tavn_gen.config import default_dict, from_dict
    d = default_dict()
    d["tracker"]["qp_max_iter"] = 1
    cfg1 = from_dict(d)
    out = tmp_path_factory.mktemp("qp1")
    codegen.generate(cfg1, out)
    t = binding.Tracker(codegen.compile_library(out))
    hover = np.array([0, 0, 0, cfg1.model.g])
    x0 = np.zeros(9)
    far = np.array([30.0, -25.0, 12.0, 0, 0, 2.5, 0, 0, 0])
    hits = 0
    for k in range(t.N + 1):
        t.set_reference(k, far, hover if k < t.N else None)
    for _ in range(30):
        X_before, U_before = t.solution()
        s, u0 = t.step_status(x0)
        if s == binding.QP_MAX_ITER:
            hits += 1
            assert np.array_equal(u0, U_before[0])
            X_after, U_after = t.solution()
            assert np.array_equal(U_after, U_before) and np.array_equal(X_after, X_before)
        assert s in (0, binding.QP_MAX_ITER)
        assert np.all(np.isfinite(u0)) and np.all(u0 >= cfg1.u_min) and np.all(u0 <= cfg1.u_max)
    assert hits > 0
