"""The Riccati active-set QP solver (templates/c/tavn_qp.c) against dense KKT solves in NumPy."""
import ctypes

import numpy as np
import pytest

from tavn_gen import binding

pytestmark = pytest.mark.compiler
NX, NU = 9, 4


def random_lq(rng, N, bound_scale=None, dense_q=True):
    """A random LQ problem: stable-ish random dynamics, PSD dense Q_k, PD dense R_k."""
    st = []
    for k in range(N + 1):
        M = rng.normal(size=(NX, NX))
        Q = M @ M.T / NX if dense_q else np.diag(rng.uniform(0.0, 2.0, NX))
        W = rng.normal(size=(NU, NU))
        R = W @ W.T / NU + 0.5 * np.eye(NU)
        A = np.eye(NX) + 0.1 * rng.normal(size=(NX, NX))
        B = rng.normal(size=(NX, NU))
        s = dict(Q=Q, q=rng.normal(size=NX), R=R, r=rng.normal(size=NU), A=A, B=B,
                 b=0.1 * rng.normal(size=NX))
        if bound_scale is None:
            s["lb"], s["ub"] = -1e6 * np.ones(NU), 1e6 * np.ones(NU)
        else:
            s["lb"] = -bound_scale * rng.uniform(0.2, 1.0, NU)
            s["ub"] = bound_scale * rng.uniform(0.2, 1.0, NU)
        st.append(s)
    return st


def dense_kkt(st, N, dx0, fixed=None, terminal=None):
    """Solve the equality-constrained QP (du components in ``fixed`` held at given values)."""
    nz = (N + 1) * NX + N * NU
    ix = lambda k: slice(k * NX, (k + 1) * NX)
    iu = lambda k: slice((N + 1) * NX + k * NU, (N + 1) * NX + (k + 1) * NU)
    H = np.zeros((nz, nz))
    h = np.zeros(nz)
    rows, rhs = [], []
    for k in range(N + 1):
        H[ix(k), ix(k)] = st[k]["Q"]
        h[ix(k)] = st[k]["q"]
    for k in range(N):
        H[iu(k), iu(k)] = st[k]["R"]
        h[iu(k)] = st[k]["r"]
        if "S" in st[k]:
            H[iu(k), ix(k)] = st[k]["S"]
            H[ix(k), iu(k)] = st[k]["S"].T
    C0 = np.zeros((NX, nz))
    C0[:, ix(0)] = np.eye(NX)
    rows.append(C0)
    rhs.append(dx0)
    for k in range(N):
        C = np.zeros((NX, nz))
        C[:, ix(k + 1)] = -np.eye(NX)
        C[:, ix(k)] = st[k]["A"]
        C[:, iu(k)] = st[k]["B"]
        rows.append(C)
        rhs.append(-st[k]["b"])
    fixed_rows = []
    for (k, i), v in sorted((fixed or {}).items()):
        C = np.zeros((1, nz))
        C[0, iu(k).start + i] = 1.0
        rows.append(C)
        rhs.append([v])
        fixed_rows.append((k, i))
    if terminal is not None:
        C = np.zeros((NX, nz))
        C[:, ix(N)] = np.eye(NX)
        rows.append(C)
        rhs.append(terminal)
    Cm = np.vstack(rows)
    d = np.concatenate([np.atleast_1d(r) for r in rhs])
    m = Cm.shape[0]
    K = np.block([[H, Cm.T], [Cm, np.zeros((m, m))]])
    sol = np.linalg.solve(K, np.concatenate([-h, d]))
    z, y = sol[:nz], sol[nz:]
    dx = np.array([z[ix(k)] for k in range(N + 1)])
    du = np.array([z[iu(k)] for k in range(N)])
    # multipliers of the fixed components: stationarity g + y = 0 -> g = -y
    off = NX * (N + 1)
    gfix = {ki: -y[off + j] for j, ki in enumerate(fixed_rows)}
    return dx, du, gfix


def reachable_target(rng, st, N, dx0, spread=1.0, shrink=0.5):
    """dx_N of a feasible input sequence (shrink * clip(spread * noise) per stage)."""
    x = dx0.copy()
    for k in range(N):
        u = shrink * np.clip(spread * rng.normal(size=NU), st[k]["lb"], st[k]["ub"])
        x = st[k]["A"] @ x + st[k]["B"] @ u + st[k]["b"]
    return x


def load(qp, st):
    for k, s in enumerate(st):
        qp.set_stage(k, **s)


def check_kkt(qp_sol, st, N, dx0, terminal=None, tol=1e-8):
    """The C solution equals the dense KKT solution of its own active set, and that set is optimal."""
    act = qp_sol["act"]
    fixed = {}
    for k in range(N):
        for i in range(NU):
            if act[k, i] < 0:
                fixed[(k, i)] = st[k]["lb"][i]
            elif act[k, i] > 0:
                fixed[(k, i)] = st[k]["ub"][i]
    dx, du, gfix = dense_kkt(st, N, dx0, fixed, terminal)
    scale = 1.0 + np.abs(du).max()
    assert np.abs(qp_sol["dx"] - dx).max() <= tol * (1.0 + np.abs(dx).max())
    assert np.abs(qp_sol["du"] - du).max() <= tol * scale
    for (k, i), g in gfix.items():
        assert qp_sol["g"][k, i] == pytest.approx(g, abs=tol * (1.0 + abs(g)))
        # dual feasibility: multiplier sign of the clamped bound
        assert g * act[k, i] <= 1e-9 * (1.0 + abs(g))
    lb = np.array([s["lb"] for s in st[:N]])
    ub = np.array([s["ub"] for s in st[:N]])
    assert np.all(du >= lb - 1e-9) and np.all(du <= ub + 1e-9)
    free = act == 0
    assert np.abs(qp_sol["g"][free]).max(initial=0.0) <= 1e-7
    return len(fixed)


@pytest.mark.parametrize("seed", range(6))
def test_unconstrained_matches_dense_kkt(lib, seed):
    rng = np.random.default_rng(seed)
    N = 10
    st = random_lq(rng, N)
    qp = binding.QP(lib, N)
    load(qp, st)
    dx0 = rng.normal(size=NX)
    assert qp.solve(dx0) == 0
    sol = qp.solution()
    assert check_kkt(sol, st, N, dx0) == 0
    assert sol["iter"] == 0


@pytest.mark.parametrize("seed", range(12))
def test_active_bounds_kkt_certificate(lib, seed):
    rng = np.random.default_rng(100 + seed)
    N = 12
    st = random_lq(rng, N, bound_scale=0.5, dense_q=seed % 2 == 0)
    qp = binding.QP(lib, N, max_iter=50)
    load(qp, st)
    dx0 = 2.0 * rng.normal(size=NX)
    assert qp.solve(dx0) == 0
    n_active = check_kkt(qp.solution(), st, N, dx0)
    assert n_active > 0


@pytest.mark.parametrize("seed", range(6))
def test_terminal_constraint(lib, seed):
    rng = np.random.default_rng(200 + seed)
    N = 8
    bounded = seed >= 3
    st = random_lq(rng, N, bound_scale=2.0 if bounded else None)
    for s in st:
        s["A"] = np.eye(NX) + 0.05 * rng.normal(size=(NX, NX))
    dx0 = rng.normal(size=NX)
    x = reachable_target(rng, st, N, dx0)
    qp = binding.QP(lib, N, max_iter=50)
    load(qp, st)
    qp.set_terminal(x)
    assert qp.solve(dx0) == 0
    sol = qp.solution()
    assert np.abs(sol["dx"][N] - x).max() <= 1e-8 * (1.0 + np.abs(x).max())
    check_kkt(sol, st, N, dx0, terminal=x)


def test_terminal_unreachable_is_reported(lib):
    rng = np.random.default_rng(7)
    N = 1   # one stage with 4 inputs cannot reach an arbitrary 9-dimensional target
    st = random_lq(rng, N)
    qp = binding.QP(lib, N)
    load(qp, st)
    qp.set_terminal(rng.normal(size=NX))
    assert qp.solve(np.zeros(NX)) == binding.QP_TERMINAL_SINGULAR
    assert "terminal" in lib.status_string(binding.QP_TERMINAL_SINGULAR)


def reach_bound(st, N, dx0):
    """An upper bound on |dx_N|_inf over every input sequence inside the boxes (NumPy: the
    transition matrices and the triangle inequality)."""
    phi = np.eye(NX)   # transition from stage k+1 to N, built backwards
    bound = np.zeros(NX)
    for k in reversed(range(N)):
        umax = np.maximum(np.abs(st[k]["lb"]), np.abs(st[k]["ub"]))
        bound += np.abs(phi @ st[k]["B"]) @ umax + np.abs(phi @ st[k]["b"])
        phi = phi @ st[k]["A"]
    return bound + np.abs(phi @ dx0)


@pytest.mark.parametrize("seed", range(4))
def test_terminal_unreachable_in_bounded_iterations(lib, seed):
    """A target beyond every input sequence in the boxes (proved by reach_bound) over 55
    bounded stages is reported unreachable after a bounded number of iterations: the
    active set (at most max_iter), then the interior point (at most 30 with the terminal
    constraint) and no multiplier method after an interior point that lost the
    constraint (fallback 3, not 2: that took 60-160 iterations here, ~600 on the field)."""
    rng = np.random.default_rng(1300 + seed)
    N = 55
    st = random_lq(rng, N, bound_scale=0.5)
    for s in st:
        s["A"] = np.eye(NX) + 0.05 * rng.normal(size=(NX, NX))
    dx0 = rng.normal(size=NX)
    target = reachable_target(rng, st, N, dx0, spread=2.0, shrink=0.9)
    j = seed % NX
    target[j] = 1.05 * reach_bound(st, N, dx0)[j] * (1 if seed % 2 else -1)
    qp = binding.QP(lib, N, max_iter=50)
    load(qp, st)
    qp.set_terminal(target)
    assert qp.solve(dx0) == binding.QP_TERMINAL_SINGULAR
    sol = qp.solution()
    assert sol["fallback"] == 3 and sol["iter"] <= 50 + 30, (sol["fallback"], sol["iter"])


def test_iteration_limit_returns_feasible_projection(lib):
    rng = np.random.default_rng(11)
    N = 12
    st = random_lq(rng, N, bound_scale=0.2)
    qp = binding.QP(lib, N, max_iter=1)
    load(qp, st)
    dx0 = 3.0 * rng.normal(size=NX)
    assert qp.solve(dx0) == binding.QP_MAX_ITER
    sol = qp.solution()
    lb = np.array([s["lb"] for s in st[:N]])
    ub = np.array([s["ub"] for s in st[:N]])
    assert np.all(sol["du"] >= lb) and np.all(sol["du"] <= ub)
    x = dx0
    for k in range(N):  # re-simulated: the iterate satisfies the dynamics
        assert np.abs(sol["dx"][k] - x).max() <= 1e-10 * (1.0 + np.abs(x).max())
        x = st[k]["A"] @ x + st[k]["B"] @ sol["du"][k] + st[k]["b"]


def test_bad_warm_start_active_set(lib):
    """A wrong initial active set (every input clamped at its upper bound) still converges."""
    rng = np.random.default_rng(21)
    N = 12
    for trial in range(5):
        st = random_lq(rng, N, bound_scale=0.5)
        qp = binding.QP(lib, N, max_iter=60)
        load(qp, st)
        for k in range(N):
            qp.st[k].act[:] = [1] * NU
        dx0 = 2.0 * rng.normal(size=NX)
        assert qp.solve(dx0) == 0
        check_kkt(qp.solution(), st, N, dx0)


def test_nonfinite_dx0_is_an_api_error(lib):
    qp = binding.QP(lib, 3)
    load(qp, random_lq(np.random.default_rng(0), 3))
    with pytest.raises(binding.TrackerError) as e:
        qp.solve(np.full(NX, np.nan))
    assert e.value.status == binding.ERR_NONFINITE_INPUT


def _with_cross_terms(rng, st, N):
    """Add S_k (du_kᵀ S_k dx_k) keeping each stage block [Q Sᵀ; S R] positive definite."""
    for k in range(N):
        M = rng.normal(size=(NX + NU, NX + NU))
        W = M @ M.T / (NX + NU) + 0.5 * np.eye(NX + NU)
        st[k]["Q"], st[k]["S"], st[k]["R"] = W[:NX, :NX], W[NX:, :NX], W[NX:, NX:]
    return st


@pytest.mark.parametrize("seed", range(8))
def test_cross_term_matches_dense_kkt(lib, seed):
    """Stage cross terms S_k (exact-Hessian SQP), with and without bounds and terminal constraint."""
    rng = np.random.default_rng(300 + seed)
    N = 10
    st = _with_cross_terms(rng, random_lq(rng, N, bound_scale=0.5 if seed % 2 else None), N)
    dx0 = rng.normal(size=NX)
    terminal = None
    if seed >= 4:
        for s in st:
            s["A"] = np.eye(NX) + 0.05 * rng.normal(size=(NX, NX))
        x = dx0.copy()
        for k in range(N):
            u = 0.5 * np.clip(rng.normal(size=NU), st[k]["lb"], st[k]["ub"])
            x = st[k]["A"] @ x + st[k]["B"] @ u + st[k]["b"]
        terminal = x
    qp = binding.QP(lib, N, max_iter=60)
    load(qp, st)
    if terminal is not None:
        qp.set_terminal(terminal)
    assert qp.solve(dx0) == 0
    check_kkt(qp.solution(), st, N, dx0, terminal=terminal)


def _factorisation(qp):
    N = qp.N
    fields = ("P", "p", "K", "k", "L", "Pi", "Kn")
    out = {f: np.array([list(getattr(qp.st[k], f)) for k in range(N + 1)]) for f in fields}
    out["M"] = np.array(list(qp.h.M))
    out["YN"] = np.array(list(qp.st[N].Y))
    return out


@pytest.mark.parametrize("seed", range(8))
@pytest.mark.parametrize("terminal", [False, True])
def test_partial_refactorisation_equals_full(lib, seed, terminal):
    """Active-set changes refactor only the stages up to the last changed one: the
    factorisation left by the solve (for its final active set) equals a full one."""
    rng = np.random.default_rng(500 + seed)
    N = 12
    st = random_lq(rng, N, bound_scale=0.5 if not terminal else 10.0)
    for s in st:
        s["A"] = np.eye(NX) + 0.05 * rng.normal(size=(NX, NX))
    dx0 = 2.0 * rng.normal(size=NX)
    qp = binding.QP(lib, N, max_iter=50)
    load(qp, st)
    x = None
    if terminal:
        x = reachable_target(rng, st, N, dx0, spread=2.0, shrink=0.9)
        qp.set_terminal(x)
    assert qp.solve(dx0) == 0
    sol = qp.solution()
    check_kkt(sol, st, N, dx0, terminal=x)
    if sol["fallback"] == 2:
        pytest.skip("method of multipliers: the last factorisation is the exact finish (full)")
    assert sol["iter"] >= 1   # at least one refactorisation after an active-set change
    part = _factorisation(qp)
    assert qp.L.fn("qp_factor")(ctypes.byref(qp.h), qp.st) == 0
    full = _factorisation(qp)
    for name, v in full.items():
        np.testing.assert_allclose(part[name], v, rtol=1e-13, atol=1e-13, err_msg=name)


def _terminal_lq_many_bounds(seed, N=30):
    """Tight bounds and a reachable terminal target over N stages: (stages, dx0, target)."""
    rng = np.random.default_rng(900 + seed)
    st = random_lq(rng, N, bound_scale=1.0)
    for s in st:
        s["A"] = np.eye(NX) + 0.05 * rng.normal(size=(NX, NX))
    dx0 = 2.0 * rng.normal(size=NX)
    return st, dx0, reachable_target(rng, st, N, dx0, spread=3.0, shrink=0.95)


@pytest.mark.parametrize("seed", range(6))
def test_terminal_with_many_active_bounds(lib, seed):
    """Tight bounds and a terminal target over 30 stages: the primal-dual active set
    wanders, the interior-point fallback (fallback 3) finds the bound set and the exact
    active-set solve finishes; the result is the dense KKT solution of an optimal set."""
    N = 30
    st, dx0, x = _terminal_lq_many_bounds(seed, N)
    qp = binding.QP(lib, N, max_iter=50)
    load(qp, st)
    qp.set_terminal(x)
    assert qp.solve(dx0) == 0
    sol = qp.solution()
    assert sol["fallback"] == 3
    assert np.abs(sol["dx"][N] - x).max() <= 1e-8 * (1.0 + np.abs(x).max())
    assert check_kkt(sol, st, N, dx0, terminal=x) >= 20


@pytest.mark.parametrize("seed", range(6))
def test_nonconvex_flag_keeps_the_convex_terminal_solutions(lib, seed):
    """The same QPs as test_terminal_with_many_active_bounds, declared possibly
    indefinite (tavn_qp.nonconvex): the flag only replaces the method of multipliers, so
    these convex QPs, which the interior point and the exact active set settle, get the
    same dense KKT solution of an optimal set, with the same iterations."""
    N = 30
    st, dx0, x = _terminal_lq_many_bounds(seed, N)
    sols = []
    for flag in (False, True):
        qp = binding.QP(lib, N, max_iter=50)
        load(qp, st)
        qp.set_terminal(x)
        qp.set_nonconvex(flag)
        assert qp.solve(dx0) == 0
        sols.append(qp.solution())
    plain, flagged = sols
    assert flagged["fallback"] == 3 and flagged["iter"] == plain["iter"]
    assert np.array_equal(flagged["act"], plain["act"])
    assert check_kkt(flagged, st, N, dx0, terminal=x) >= 20


@pytest.mark.parametrize("seed", range(6))
def test_interior_point_starts_from_the_last_multipliers(lib, seed):
    """The many-bounds terminal QPs with a state gradient 1000x larger (bound multipliers
    ~1e3-1e4, far above the start 10 (1 + |r|)): solved once, then perturbed (q 2 %
    larger) and solved again from the free set in the same stages, the interior point
    starts from the kept multipliers' scale and needs fewer iterations than a fresh solve
    of the perturbed QP; both are the dense KKT solution of an optimal set."""
    N = 30
    st, dx0, x = _terminal_lq_many_bounds(seed, N)
    for s in st:
        s["q"] = 1e3 * s["q"]
    st2 = [dict(s, q=1.02 * s["q"]) for s in st]
    fresh = binding.QP(lib, N, max_iter=50)
    load(fresh, st2)
    fresh.set_terminal(x)
    assert fresh.solve(dx0) == 0
    cold = fresh.solution()
    qp = binding.QP(lib, N, max_iter=50)
    load(qp, st)
    qp.set_terminal(x)
    assert qp.solve(dx0) == 0
    load(qp, st2)
    for k in range(N):
        qp.st[k].act[:] = [0] * NU
    assert qp.solve(dx0) == 0
    warm = qp.solution()
    assert cold["fallback"] == 3 and warm["fallback"] == 3
    assert warm["iter"] < cold["iter"], (warm["iter"], cold["iter"])
    for sol in (cold, warm):
        check_kkt(sol, st2, N, dx0, terminal=x)


def _fixed_of(act, st, N):
    return {(k, i): (st[k]["lb"][i] if act[k, i] < 0 else st[k]["ub"][i])
            for k in range(N) for i in range(NU) if act[k, i]}


def _set_is_optimal(st, N, act, du, gfix, tol=1e-9):
    """The reference's verdict on an active set: free inputs inside the box, clamped ones'
    multipliers of the right sign (g > 0 at lb, g < 0 at ub)."""
    for k in range(N):
        for i in range(NU):
            if act[k, i] == 0 and not (st[k]["lb"][i] - tol <= du[k, i] <= st[k]["ub"][i] + tol):
                return False
            if act[k, i] and act[k, i] * gfix[(k, i)] > tol:
                return False
    return True


@pytest.mark.parametrize("seed", range(8))
def test_solve_active_with_the_optimal_set(lib, seed):
    """tavn_qp_solve_active given the active set of a full solve: status 0 and the dense KKT
    solution of that set (with and without the terminal constraint)."""
    rng = np.random.default_rng(500 + seed)
    N = 12
    st = random_lq(rng, N, bound_scale=0.4)
    dx0 = rng.normal(size=NX)
    terminal = reachable_target(rng, st, N, dx0) if seed % 2 else None
    qp = binding.QP(lib, N, max_iter=60)
    load(qp, st)
    if terminal is not None:
        qp.set_terminal(terminal)
    assert qp.solve(dx0) == 0
    act = qp.solution()["act"].copy()
    assert np.count_nonzero(act) > 0
    other = binding.QP(lib, N, max_iter=60)
    load(other, st)
    if terminal is not None:
        other.set_terminal(terminal)
    assert other.solve_active(dx0, act) == 0
    check_kkt(other.solution(), st, N, dx0, terminal=terminal)


@pytest.mark.parametrize("seed", range(8))
def test_solve_active_judges_other_sets_like_the_dense_kkt(lib, seed):
    """A perturbed active set, and a Hessian made indefinite on the clamped inputs: the
    returned step is the dense KKT solution of the given set, and status 0 exactly when
    NumPy finds that set optimal (else 1)."""
    rng = np.random.default_rng(600 + seed)
    N = 10
    st = random_lq(rng, N, bound_scale=0.4)
    dx0 = rng.normal(size=NX)
    qp = binding.QP(lib, N, max_iter=60)
    load(qp, st)
    assert qp.solve(dx0) == 0
    act = qp.solution()["act"].copy()
    clamped = np.argwhere(act != 0)
    if seed % 2:   # indefinite on the clamped inputs (the Riccati factors the free ones)
        for k, i in clamped:
            st[k]["R"][i, i] = -3.0
    else:          # a wrong set: one clamped input freed, one free input clamped
        k, i = clamped[rng.integers(len(clamped))]
        act[k, i] = 0
        k, i = np.argwhere(act == 0)[rng.integers(np.count_nonzero(act == 0))]
        act[k, i] = 1
    other = binding.QP(lib, N, max_iter=60)
    load(other, st)
    status = other.solve_active(dx0, act)
    dx, du, gfix = dense_kkt(st, N, dx0, _fixed_of(act, st, N))
    sol = other.solution()
    assert np.abs(sol["du"] - du).max() <= 1e-8 * (1.0 + np.abs(du).max())
    assert np.abs(sol["dx"] - dx).max() <= 1e-8 * (1.0 + np.abs(dx).max())
    assert status == (0 if _set_is_optimal(st, N, act, du, gfix) else 1)
    assert np.array_equal(sol["act"], act)   # the given set is kept


def test_solve_active_rejects_bad_input(lib):
    qp = binding.QP(lib, 4, max_iter=10)
    load(qp, random_lq(np.random.default_rng(0), 4, bound_scale=0.5))
    with pytest.raises(ValueError, match="act"):
        qp.solve_active(np.zeros(NX), np.full((4, NU), 2))
    with pytest.raises(ValueError, match=r"act: shape \(3, 4\), expected \(4, 4\)"):
        qp.solve_active(np.zeros(NX), np.zeros((3, NU)))
    with pytest.raises(binding.TrackerError) as e:
        qp.solve_active(np.full(NX, np.nan), np.zeros((4, NU)))
    assert e.value.status == binding.ERR_NONFINITE_INPUT
