"""The generated C planner against IPOPT on the same NLP (tavn_gen.planner) and NumPy checks."""
import numpy as np
import pytest

from tavn_gen import binding, reference
from tavn_gen.bench_planner import random_problem
from tavn_gen.camera import Camera
from tavn_gen.pbvs import interpolate
from tavn_gen.planner import solve_ovs
from tavn_gen.rotations import wrap_angle
from tavn_gen.scenario import load_scenario

from plan_checks import assert_feasible_plan

pytestmark = pytest.mark.compiler


@pytest.fixture(scope="module")
def planner(neo_build):
    return binding.Planner(neo_build)


def _check_against_ipopt(cfg, sol, x0, xg, P, t_f, f_ext=None):
    fe = np.zeros(3) if f_ext is None else np.asarray(f_ext, float)
    ref = solve_ovs(cfg, x0, xg, P, t_f, f_ext=fe)
    assert ref.success, ref.status
    assert sol.status == 0, sol.message
    assert abs(sol.objective - ref.objective) <= 1e-3 * abs(ref.objective)
    N = cfg.planner.N
    xg_u = assert_feasible_plan(cfg, sol, x0, xg, t_f / N, fe)
    # the objective as reported equals the objective recomputed in NumPy
    Q, R = np.array(cfg.planner.Q), np.array(cfg.planner.R)
    f = 0.0
    for k in range(N):
        e = sol.x[k] - xg_u
        du = sol.u[k] - np.array(cfg.planner.u_ref)
        rk = reference.image_residual(cfg, sol.x[k], P, cfg.planner.pixel_target)
        f += 0.5 * (Q @ e**2 + R @ du**2 + rk @ rk)
    assert sol.objective == pytest.approx(f, rel=1e-9)
    return ref


@pytest.mark.parametrize("t_f", [10.2, 7.5, 6.6, 5.1])
def test_paper_sim_matches_ipopt(cfg, planner, t_f):
    sc = load_scenario("paper-sim")
    xg, P = sc.goal(cfg)
    planner.reset()
    sol = planner.solve(sc.x0, xg, P, t_f)
    _check_against_ipopt(cfg, sol, sc.x0, xg, P, t_f)


@pytest.mark.parametrize("f_ext", [(1.2, -0.8, 0.3), (-0.6, 1.5, -0.4)])
def test_disturbance_matches_ipopt_with_the_same_f_ext(cfg, planner, f_ext):
    """A steady external force (the observer's estimate at a re-plan) in the C planner's
    dynamics: the same optimum as IPOPT with the same f_ext, the RK4 defects re-simulated
    in NumPy with it, and a different plan than at f_ext = 0."""
    sc = load_scenario("paper-sim")
    xg, P = sc.goal(cfg)
    try:
        planner.reset()
        planner.set_disturbance(f_ext)
        sol = planner.solve(sc.x0, xg, P, 6.6)
        _check_against_ipopt(cfg, sol, sc.x0, xg, P, 6.6, f_ext)
        planner.set_disturbance(np.zeros(3))
        planner.reset()
        calm = planner.solve(sc.x0, xg, P, 6.6)
    finally:
        planner.set_disturbance(np.zeros(3))
    assert calm.status == 0
    assert np.abs(calm.u - sol.u).max() > 1e-2    # the force changes the plan


def test_set_disturbance_checks_its_input(planner):
    for bad in ([np.nan, 0, 0], [0, np.inf, 0]):
        with pytest.raises(binding.TrackerError):
            planner.set_disturbance(bad)
    with pytest.raises(ValueError):
        planner.set_disturbance([1.0, 2.0])


def test_random_cases_match_ipopt(cfg, planner):
    rng = np.random.default_rng(2026)
    cam = Camera.from_config(cfg)
    done = 0
    while done < 20:
        x0, xg, P, t_f = random_problem(cfg, rng)
        if cam.point_in_camera(x0, P)[2] < 1.0:
            continue
        planner.reset()
        sol = planner.solve(x0, xg, P, t_f)
        _check_against_ipopt(cfg, sol, x0, xg, P, t_f)
        done += 1


def test_warm_start_converges_faster(cfg, planner):
    sc = load_scenario("paper-sim")
    xg, P = sc.goal(cfg)
    planner.reset()
    cold = planner.solve(sc.x0, xg, P, 6.6)
    xg2 = xg + np.array([0.05, -0.05, 0.03, 0, 0, 0.02, 0, 0, 0])
    warm = planner.solve(sc.x0, xg2, P, 6.6)
    assert warm.iterations < cold.iterations
    _check_against_ipopt(cfg, warm, sc.x0, xg2, P, 6.6)


def _is_pbvs_fallback(cfg, sol, x0, xg, t_f):
    ref = interpolate(x0, xg, t_f, cfg.planner.N, g=cfg.model.g)
    assert np.all(np.isfinite(sol.x)) and np.all(np.isfinite(sol.u))
    assert np.allclose(sol.x[1:-1, :3], ref.x[1:-1, :3], atol=1e-9)
    assert np.all(sol.u >= cfg.u_min) and np.all(sol.u <= cfg.u_max)


def test_unreachable_goal_reports_and_falls_back(cfg, planner):
    sc = load_scenario("paper-sim")
    xg, P = sc.goal(cfg)
    planner.reset()
    sol = planner.solve(sc.x0, xg, P, 0.8)   # 20.6 m in 0.8 s is beyond the thrust and tilt limits
    assert sol.status != 0 and sol.message != "success"
    _is_pbvs_fallback(cfg, sol, sc.x0, xg, 0.8)


def test_target_behind_camera_at_goal(cfg, planner):
    sc = load_scenario("paper-sim")
    xg, P = sc.goal(cfg)
    xg_back = xg.copy()
    xg_back[5] += np.pi   # looking away from the target at the goal
    with pytest.raises(binding.TrackerError) as e:
        planner.solve(sc.x0, xg_back, P, 6.6)
    assert e.value.status == binding.ERR_TARGET_BEHIND
    assert "behind" in e.value.message


@pytest.mark.parametrize("bad", ["tf0", "tfneg", "tfnan", "x0nan", "goalinf", "targetnan"])
def test_bad_inputs_are_api_errors(cfg, planner, bad):
    sc = load_scenario("paper-sim")
    xg, P = sc.goal(cfg)
    x0 = sc.x0.copy()
    t_f = 6.6
    if bad == "tf0":
        t_f = 0.0
    elif bad == "tfneg":
        t_f = -1.0
    elif bad == "tfnan":
        t_f = float("nan")
    elif bad == "x0nan":
        x0[4] = np.nan
    elif bad == "goalinf":
        xg = xg.copy()
        xg[0] = np.inf
    else:
        P = P.copy()
        P[2] = np.nan
    with pytest.raises(binding.TrackerError) as e:
        planner.solve(x0, xg, P, t_f)
    assert e.value.status in (binding.ERR_ARGUMENT, binding.ERR_NONFINITE_INPUT)
    sol = e.value.u0                      # the PlannerSolution of the failed call
    if np.all(np.isfinite(x0)) and np.all(np.isfinite(xg)):
        # x0 and the goal were valid: the PBVS poses are stored as the fallback
        ref = interpolate(x0, xg, 1.0, cfg.planner.N)
        assert np.all(np.isfinite(sol.x)) and np.all(np.isfinite(sol.u))
        assert np.allclose(sol.x[:, :3], ref.x[:, :3], atol=1e-9)
        assert np.all(sol.u >= cfg.u_min) and np.all(sol.u <= cfg.u_max)
    # a later valid solve still works
    planner.reset()
    assert planner.solve(sc.x0, sc.goal(cfg)[0], sc.goal(cfg)[1], 7.5).status == 0


def test_cold_start_is_the_minimum_jerk_flight(cfg, planner):
    """The C cold start equals its NumPy twin, and both are what they claim: at rest at
    the ends, velocities the derivative of the positions, thrust T R(φ,θ,ψ) e3 = a + g e3."""
    from tavn_gen.initial_guess import minimum_jerk
    from tavn_gen.rotations import euler_to_R
    rng = np.random.default_rng(5)
    for _ in range(10):
        x0 = np.array([*rng.uniform(-5, 5, 3), 0, 0, rng.uniform(-3, 3), 0, 0, 0])
        xg = np.array([*rng.uniform(-5, 5, 3), 0, 0, rng.uniform(-3, 3), 0, 0, 0])
        t_f = rng.uniform(4.0, 12.0)
        X, U = planner.cold_start(x0, xg, t_f)
        ref = minimum_jerk(x0, xg, t_f, cfg.planner.N, g=cfg.model.g,
                           u_min=cfg.u_min, u_max=cfg.u_max)
        assert np.allclose(X, ref.x, rtol=0, atol=1e-12)
        assert np.allclose(U, ref.u, rtol=0, atol=1e-12)
        N, h = cfg.planner.N, t_f / cfg.planner.N
        assert np.all(X[0] == x0) and np.allclose(X[N, 6:9], 0.0, atol=1e-15)
        assert abs(wrap_angle(X[N, 5] - xg[5])) < 1e-12
        # central differences of the quintic positions: O(h²) from the velocities
        dp = (X[2:, :3] - X[:-2, :3]) / (2 * h)
        assert np.abs(dp - X[1:-1, 6:9]).max() <= 0.05 * max(1.0, np.abs(X[:, 6:9]).max())
        tau = np.arange(N + 1) / N
        sdd = 60 * tau * (1 - tau) * (1 - 2 * tau) / t_f**2
        for k in range(1, N):
            if np.any(U[k] <= cfg.u_min) or np.any(U[k] >= cfg.u_max):
                continue
            a = sdd[k] * (xg[:3] - x0[:3]) + [0, 0, cfg.model.g]
            thrust = U[k, 3] * euler_to_R(X[k, 3], X[k, 4], X[k, 5])[:, 2]
            assert np.allclose(thrust, a, rtol=0, atol=1e-9)


@pytest.mark.parametrize("bad", ["x0nan", "goalinf", "tf0", "tfnan"])
def test_cold_start_bad_inputs_are_api_errors(cfg, planner, bad):
    sc = load_scenario("paper-sim")
    xg, _ = sc.goal(cfg)
    x0, t_f = sc.x0.copy(), 6.6
    if bad == "x0nan":
        x0[2] = np.nan
    elif bad == "goalinf":
        xg = xg.copy()
        xg[1] = np.inf
    elif bad == "tf0":
        t_f = 0.0
    else:
        t_f = float("nan")
    with pytest.raises(binding.TrackerError) as e:
        planner.cold_start(x0, xg, t_f)
    assert e.value.status in (binding.ERR_ARGUMENT, binding.ERR_NONFINITE_INPUT)
    from tavn_gen.initial_guess import minimum_jerk
    with pytest.raises(ValueError):
        minimum_jerk(x0, xg, t_f, cfg.planner.N)


def test_start_with_the_target_behind_the_camera_is_solved_not_refused(cfg, planner):
    """Starts facing away from the target (the image residual is bounded behind the
    camera) are solve outcomes, never TARGET_BEHIND or TARGET_LOST; where C converges it
    matches IPOPT.  (Known weakness: on 4 of these 6 the SQP still runs out of iterations
    in the large-residual region where IPOPT converges.)"""
    from tavn_gen.bench_planner import field_problem
    rng = np.random.default_rng(31)
    cam = Camera.from_config(cfg)
    done = converged = 0
    while done < 6:
        x0, xg, P, t_f = field_problem(cfg, rng)
        if cam.point_in_camera(x0, P)[2] > -0.5:
            continue
        ref = solve_ovs(cfg, x0, xg, P, t_f)
        if not ref.success:
            continue
        planner.reset()
        sol = planner.solve(x0, xg, P, t_f)
        assert sol.status not in (binding.PLANNER_TARGET_LOST, binding.ERR_TARGET_BEHIND)
        if sol.status == 0:
            _check_against_ipopt(cfg, sol, x0, xg, P, t_f)
            converged += 1
        done += 1
    assert converged >= 2


def _check_cut_short(cfg, planner, sol, x0, xg, t_f, budget):
    """A budget-limited solve: within the budget, and CUT_SHORT with a dynamically
    feasible iterate (NumPy RK4), CUT_SHORT_FALLBACK with the PBVS poses, or converged."""
    N, h = cfg.planner.N, t_f / cfg.planner.N
    assert sol.iterations <= budget
    if sol.status == binding.PLANNER_CUT_SHORT:
        d = max(np.abs(reference.rk4(cfg, sol.x[k], sol.u[k], np.zeros(3), h,
                                     cfg.planner.rk4_substeps) - sol.x[k + 1]).max()
                for k in range(N))
        assert d <= 1e-6 and np.all(sol.x[0] == x0)
        assert np.all(sol.u >= cfg.u_min) and np.all(sol.u <= cfg.u_max)
        assert "cut short" in sol.message
    elif sol.status == binding.PLANNER_CUT_SHORT_FALLBACK:
        _is_pbvs_fallback(cfg, sol, x0, xg, t_f)
    else:
        assert sol.status == 0


def test_budget_cuts_short_with_a_feasible_iterate(cfg, planner):
    """An iteration budget returns CUT_SHORT with a dynamically feasible iterate (NumPy
    RK4), or CUT_SHORT_FALLBACK with the PBVS poses; a spent deadline stops at once.
    (Paper-sim converges in about 6 iterations, before its first feasible iterate, so
    CUT_SHORT itself is looked for on the first field problems that show it.)"""
    from tavn_gen.bench_planner import random_problems
    sc = load_scenario("paper-sim")
    xg, P = sc.goal(cfg)
    seen = set()
    try:
        for budget in (1, 4, 8, 12):
            planner.set_budget(budget)
            planner.reset()
            sol = planner.solve(sc.x0, xg, P, 5.1)
            _check_cut_short(cfg, planner, sol, sc.x0, xg, 5.1, budget)
            seen.add(sol.status)
        for x0, xg2, P2, t_f in random_problems(cfg, 40, seed=1, generator="field"):
            for budget in (6, 10, 14):
                planner.set_budget(budget)
                planner.reset()
                sol = planner.solve(x0, xg2, P2, t_f)
                _check_cut_short(cfg, planner, sol, x0, xg2, t_f, budget)
                seen.add(sol.status)
            if binding.PLANNER_CUT_SHORT in seen:
                break
        assert binding.PLANNER_CUT_SHORT in seen
        assert binding.PLANNER_CUT_SHORT_FALLBACK in seen
        planner.set_budget(0, deadline_us=1e-3)
        planner.reset()
        sol = planner.solve(sc.x0, xg, P, 5.1)
        assert sol.status == binding.PLANNER_CUT_SHORT_FALLBACK and sol.iterations == 0
    finally:
        planner.set_budget(0)
    planner.reset()
    assert planner.solve(sc.x0, xg, P, 5.1).status == 0


def test_min_tf_is_the_numpy_bound_and_ipopt_fails_below_it(cfg, planner):
    from tavn_gen.feasibility import min_tf
    from tavn_gen.bench_planner import field_problem
    rng = np.random.default_rng(8)
    for _ in range(30):
        x0, xg, _, _ = field_problem(cfg, rng)
        assert planner.min_tf(x0, xg) == pytest.approx(min_tf(cfg, x0, xg), rel=1e-12)
    sc = load_scenario("paper-sim")
    xg, P = sc.goal(cfg)
    t_min = min_tf(cfg, sc.x0, xg)
    assert 2.0 < t_min < 5.1
    # below the bound no input sequence reaches the goal: IPOPT cannot succeed either
    ref = solve_ovs(cfg, sc.x0, xg, P, 0.95 * t_min)
    assert not ref.success
