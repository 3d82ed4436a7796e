"""The tracker with soft state constraints (config ``constraints:``): the converged RTI
(repeated step at a fixed x0) equals IPOPT on the tracker OCP rebuilt from the manifest
with the same soft constraints written as explicit slacks; a plan that has to violate
them is reported; the default build has none."""
import casadi as ca
import numpy as np
import pytest

from tavn_gen import binding, codegen
from tavn_gen.config import default_dict, from_dict
from tavn_gen.rotations import wrap_angle
from test_tracker import ocp_from_manifest

pytestmark = pytest.mark.compiler

BOX = dict(z_min=-1.0, z_max=1.0, x_max=2.5, v_max=2.0, tilt_max=0.3, weight=1e4, tolerance=0.01)


@pytest.fixture(scope="module")
def sc_lib(tmp_path_factory):
    d = default_dict()
    d["constraints"] = BOX
    out = tmp_path_factory.mktemp("tracker_sc")
    codegen.generate(from_dict(d), out)
    codegen.compile_library(out, make_args=(
        "CFLAGS=-std=c99 -O2 -fno-math-errno -Wall -Wextra -Wpedantic -Werror",))
    return binding.Library(out)


def rows_from_manifest(man):
    """[(name, index or None for the speed, lo, hi)] and the weight, from the manifest."""
    c = man["constraints"]
    rows = [(r["name"], None if r["name"] == "speed" else r["state_index"][0], r["lo"], r["hi"])
            for r in c["rows"]]
    return rows, c["weight"], c["tolerance"]


def row_value(name, idx, x):
    return np.linalg.norm(x[6:9]) if name == "speed" else x[idx]


def violations(rows, X):
    """(N, rows) violation of each row at nodes 1..N of X."""
    out = np.zeros((len(X) - 1, len(rows)))
    for k in range(1, len(X)):
        for j, (name, idx, lo, hi) in enumerate(rows):
            y = row_value(name, idx, X[k])
            out[k - 1, j] = max(0.0, (lo - y) if lo is not None else 0.0,
                                (y - hi) if hi is not None else 0.0)
    return out


def soft_ocp(man):
    """IPOPT on the tracker OCP (½ Σ |x_k - r_k|²_Q + |u_k - u_r|²_R + ½|x_N - r_N|²_P) with
    the manifest's rows at nodes 1..N as y + s_lo >= lo, y - s_hi <= hi, s >= 0 and
    weight Σ s in the objective (the exact l1 penalty with explicit slacks)."""
    base = ocp_from_manifest(man)
    F, t = base["F"], man["tracker"]
    N = t["N"]
    Q, R, P = (np.array(t[k]) for k in ("Q", "R", "P"))
    rows, weight, _ = rows_from_manifest(man)
    opti = ca.Opti()
    X, U = opti.variable(9, N + 1), opti.variable(4, N)
    S = opti.variable(2 * len(rows), N)
    x0, Xr, Ur, fe = opti.parameter(9), opti.parameter(9, N + 1), opti.parameter(4, N), opti.parameter(3)
    J = 0
    for k in range(N):
        J += 0.5 * ca.sumsqr(np.sqrt(Q) * (X[:, k] - Xr[:, k])) \
            + 0.5 * ca.sumsqr(np.sqrt(R) * (U[:, k] - Ur[:, k]))
        opti.subject_to(X[:, k + 1] == F(X[:, k], U[:, k], fe))
        opti.subject_to(opti.bounded(np.array(t["u_min"]), U[:, k], np.array(t["u_max"])))
    J += 0.5 * ca.sumsqr(np.sqrt(P) * (X[:, N] - Xr[:, N]))
    for k in range(1, N + 1):
        for j, (name, idx, lo, hi) in enumerate(rows):
            y = ca.sqrt(ca.sumsqr(X[6:9, k]) + 1e-14) if name == "speed" else X[idx, k]
            if lo is not None:
                opti.subject_to(y + S[2 * j, k - 1] >= lo)
            if hi is not None:
                opti.subject_to(y - S[2 * j + 1, k - 1] <= hi)
    opti.subject_to(ca.vec(S) >= 0)
    J += weight * ca.sum1(ca.sum2(S))
    opti.subject_to(X[:, 0] == x0)
    opti.minimize(J)
    opti.solver("ipopt", {"print_time": False},
                {"print_level": 0, "sb": "yes", "tol": 1e-11, "max_iter": 3000,
                 "bound_relax_factor": 0.0})   # exact bounds: weight * relaxation is no noise
    return dict(opti=opti, X=X, U=U, S=S, x0=x0, Xr=Xr, Ur=Ur, fe=fe)


def objective(man, X, U, Xr, Ur):
    """The soft OCP's objective at (X, U) with the slacks at their optimum (the violations)."""
    t = man["tracker"]
    Q, R, P = (np.array(t[k]) for k in ("Q", "R", "P"))
    rows, weight, _ = rows_from_manifest(man)
    e = X - Xr
    e[:, 5] = wrap_angle(e[:, 5])
    N = len(U)
    f = 0.5 * sum(Q @ e[k] ** 2 + R @ (U[k] - Ur[k]) ** 2 for k in range(N)) + 0.5 * P @ e[N] ** 2
    return f + weight * violations(rows, X).sum()


def case(rng, kind, box):
    """x0 heading into one face of the box, the reference beyond it."""
    x0 = np.concatenate([rng.uniform(-0.3, 0.3, 3), rng.uniform(-0.1, 0.1, 2),
                         rng.uniform(-0.3, 0.3, 1), rng.uniform(-0.3, 0.3, 3)])
    xr = np.zeros(9)
    xr[5] = x0[5] + rng.uniform(-0.3, 0.3)
    if kind == "floor":
        x0[2] = box["z_min"] + rng.uniform(0.05, 0.4)
        x0[8] = -rng.uniform(0.5, 1.5)
        xr[2] = box["z_min"] - rng.uniform(0.5, 1.5)
    elif kind == "ceiling":
        x0[2] = box["z_max"] - rng.uniform(0.05, 0.4)
        x0[8] = rng.uniform(0.5, 1.5)
        xr[2] = box["z_max"] + rng.uniform(0.5, 1.5)
    elif kind == "fence":
        x0[0] = box["x_max"] - rng.uniform(0.3, 1.0)
        x0[6] = rng.uniform(0.5, 1.5)
        xr[0] = box["x_max"] + rng.uniform(1.0, 3.0)
    elif kind == "speed":
        d = rng.normal(size=2)
        d /= np.linalg.norm(d)
        x0[:2] = -2.0 * d
        x0[6:8] = 1.5 * d
        xr[:2] = 2.0 * d
    else:   # tilt: a sideways step that wants more than tilt_max
        x0[1] = rng.choice([-1, 1]) * rng.uniform(2.0, 3.0)
    return x0, xr, rng.uniform(-0.3, 0.3, 3)


KINDS = ("floor", "ceiling", "fence", "speed", "tilt")


def converge(t, x0, iters=400):
    """Repeated steps at x0 until the plan stops moving; (X, U, last status)."""
    Xp = Up = None
    for _ in range(iters):
        s, u0 = t.step_status(x0)
        assert s in (0, binding.TRACKER_STATE_VIOLATION), s
        assert np.all(np.isfinite(u0))
        X, U = t.solution()
        if Xp is not None and np.abs(X - Xp).max() < 1e-9 and np.abs(U - Up).max() < 1e-9:
            return X, U, s
        Xp, Up = X, U
    raise AssertionError("repeated step did not converge")


def test_manifest_carries_the_rows_for_the_tracker(sc_lib, lib):
    rows, weight, tol = rows_from_manifest(sc_lib.manifest)
    assert [r[0] for r in rows] == ["x", "z", "roll", "pitch", "speed"]
    assert weight == BOX["weight"] and tol == BOX["tolerance"]
    assert "constraints" not in lib.manifest          # the default build has none
    t = binding.Tracker(lib)
    for k in range(t.N + 1):
        t.set_reference(k, np.array([0, 0, -5.0, 0, 0, 0, 0, 0, 0]), [0, 0, 0, 9.81] if k < t.N else None)
    assert t.step_status(np.zeros(9))[0] == 0 and t.state_violation() == 0.0


@pytest.mark.parametrize("kind", KINDS)
def test_converged_tracker_equals_ipopt_with_slacks(sc_lib, kind):
    """Two random cases per face (10 in all) with the row active at the solution: the
    converged tracker reaches IPOPT's objective on the soft OCP and its states."""
    man = sc_lib.manifest
    N = man["tracker"]["N"]
    rows, weight, tol = rows_from_manifest(man)
    hover = np.array([0, 0, 0, man["model"]["g"]])
    o = soft_ocp(man)
    rng = np.random.default_rng(100 + KINDS.index(kind))
    for _ in range(2):
        x0, xr, fe = case(rng, kind, BOX)
        Xr, Ur = np.tile(xr, (N + 1, 1)), np.tile(hover, (N, 1))
        t = binding.Tracker(sc_lib)
        t.set_references(Xr, Ur)
        t.set_disturbance(fe)
        for k in range(N + 1):
            t.set_guess(k, x0, hover if k < N else None)
        X, U, s = converge(t, x0)
        opti = o["opti"]
        opti.set_value(o["x0"], x0)
        opti.set_value(o["Xr"], Xr.T)
        opti.set_value(o["Ur"], Ur.T)
        opti.set_value(o["fe"], fe)
        opti.set_initial(o["X"], np.tile(x0, (N + 1, 1)).T)
        opti.set_initial(o["U"], Ur.T)
        opti.set_initial(o["S"], 0.0)
        sol = opti.solve()
        Xi, Ui = np.array(sol.value(o["X"])).T, np.array(sol.value(o["U"])).T
        # both objectives from the states, by the same NumPy formula (IPOPT's slacks
        # equal the violations at its solution)
        f_ip = objective(man, Xi, Ui, Xr, Ur)
        assert abs(f_ip - float(sol.value(opti.f))) <= 1e-8 * f_ip
        f_c = objective(man, X, U, Xr, Ur)
        assert abs(f_c - f_ip) <= 1e-8 * f_ip, (kind, f_c, f_ip)
        # states and inputs to 1e-4: on a weakly active row (multiplier z) the QP's
        # interior point stops at a slack ~ mu/z (mu ~ 1e-11 weight), 1e-7 in z and 1e-4
        # in the thrust on one ceiling case, where the objectives agree to 1e-11
        assert np.abs(X - Xi).max() <= 1e-4, kind
        assert np.abs(U - Ui).max() <= 1e-4, kind
        # the face of this case is active (at its bound within 1e-6, or violated)
        j = {"floor": "z", "ceiling": "z", "fence": "x", "speed": "speed", "tilt": None}[kind]
        names = [r[0] for r in rows]
        cols = [names.index("roll"), names.index("pitch")] if j is None else [names.index(j)]
        near = []
        for k in range(1, N + 1):
            for c in cols:
                name, idx, lo, hi = rows[c]
                y = row_value(name, idx, X[k])
                near.append(min(abs(y - lo) if lo is not None else np.inf,
                                abs(y - hi) if hi is not None else np.inf))
        viol = violations(rows, X)
        assert min(near) <= 1e-6 or viol[:, cols].max() > 0, kind
        # the violation statistic and the status agree with the plan
        assert t.state_violation() == pytest.approx(viol.max(), abs=1e-12)
        assert (s == binding.TRACKER_STATE_VIOLATION) == (viol.max() > tol)


def test_forced_violation_is_reported_and_bad_input_is_safe(sc_lib):
    """Starting 0.5 m below the floor the plan must violate it at node 1: status
    TRACKER_STATE_VIOLATION with a finite, in-bounds command; NaN / huge x0 give their
    API status and the safe command."""
    man = sc_lib.manifest
    u_min, u_max = np.array(man["tracker"]["u_min"]), np.array(man["tracker"]["u_max"])
    t = binding.Tracker(sc_lib)
    hover = [0, 0, 0, man["model"]["g"]]
    for k in range(t.N + 1):
        t.set_reference(k, np.zeros(9), hover if k < t.N else None)
    x0 = np.zeros(9)
    x0[2] = BOX["z_min"] - 0.5
    s, u = t.step_status(x0)
    assert s == binding.TRACKER_STATE_VIOLATION
    assert "soft state constraint" in sc_lib.status_string(s)
    assert np.all(np.isfinite(u)) and np.all(u >= u_min) and np.all(u <= u_max)
    assert u[3] > man["model"]["g"]                     # climbing back
    X, _ = t.solution()
    rows, _, _ = rows_from_manifest(man)
    assert t.state_violation() == pytest.approx(violations(rows, X).max(), abs=1e-12)
    assert t.state_violation() > BOX["tolerance"]
    u_plan = t.solution()[1][0]
    for bad in (np.nan, np.inf):
        xb = x0.copy()
        xb[2] = bad
        s, u = t.step_status(xb)
        assert s == binding.ERR_NONFINITE_INPUT
        assert np.array_equal(u, u_plan)
    s, u = t.step_status(np.full(9, 1e9))
    assert s == binding.ERR_INPUT_RANGE and np.array_equal(u, u_plan)
    # far outside every face (finite input): still a status and a finite command
    s, u = t.step_status(np.array([50.0, -40.0, 30.0, 0.5, -0.5, 2.0, 8.0, -8.0, 5.0]))
    assert s in (0, binding.QP_MAX_ITER, binding.TRACKER_STATE_VIOLATION)
    assert np.all(np.isfinite(u)) and np.all(u >= u_min) and np.all(u <= u_max)
    assert np.isfinite(t.state_violation())
