import numpy as np
import pytest

from tavn_gen import reference
from tavn_gen.camera import Camera
from tavn_gen.planner import (PlannerError, build_nlp, pixel_errors, solve_feasible_pbvs,
                              solve_ovs)
from tavn_gen.rotations import unwrap_near
from tavn_gen.scenario import load_scenario
from tavn_gen.trajectory import Trajectory

TF = (10.2, 7.5, 6.6, 5.1)


@pytest.fixture(scope="module")
def problem(cfg):
    s = load_scenario("paper-sim")
    xg, P = s.goal(cfg)
    return s.x0, xg, P


@pytest.fixture(scope="module")
def plans(cfg, problem):
    x0, xg, P = problem
    return {tf: solve_ovs(cfg, x0, xg, P, tf) for tf in TF}


def _numpy_objective(cfg, traj, x_goal, P):
    """Eq. 4 recomputed with the NumPy camera (no CasADi)."""
    cam = Camera.from_config(cfg)
    Q = np.array(cfg.planner.Q)
    R = np.array(cfg.planner.R)
    Hd = cfg.H.diagonal()
    u_ref = np.array(cfg.planner.u_ref)
    p_i = np.array(cfg.planner.pixel_target)
    J = 0.0
    for k in range(traj.N):
        dx = traj.x[k] - x_goal
        du = traj.u[k] - u_ref
        e = cam.project(traj.x[k], P) - p_i
        J += 0.5 * dx @ (Q * dx) + 0.5 * du @ (R * du) + 0.5 * e @ (Hd * e)
    return J


@pytest.mark.parametrize("tf", TF)
def test_converges_and_is_consistent(cfg, problem, plans, tf):
    x0, xg, P = problem
    r = plans[tf]
    tr = r.trajectory
    assert r.success and r.status == "Solve_Succeeded" and r.solver == "ipopt"
    assert 0 < r.iterations <= cfg.planner.max_iter and r.solve_time_s > 0
    assert tr.N == cfg.planner.N and tr.t_f == tf
    assert np.allclose(np.diff(tr.t), tf / cfg.planner.N, rtol=0, atol=1e-12)
    # boundary conditions
    assert np.array_equal(tr.x[0], x0)
    g = xg.copy()
    g[5] = unwrap_near(g[5], x0[5])
    assert np.abs(tr.x[-1] - g).max() <= 1e-8
    # dynamics re-simulated with the independent NumPy RK4
    h = tf / cfg.planner.N
    defects = [np.abs(reference.rk4(cfg, tr.x[k], tr.u[k], np.zeros(3), h,
                                    cfg.planner.rk4_substeps) - tr.x[k + 1]).max()
               for k in range(tr.N)]
    assert max(defects) <= 1e-8
    assert r.constraint_violation <= 1e-8
    # box limits
    assert np.all(tr.u >= cfg.u_min) and np.all(tr.u <= cfg.u_max)
    # objective recomputed in NumPy
    assert r.objective == pytest.approx(_numpy_objective(cfg, tr, g, P), rel=1e-9)
    assert r.objective == pytest.approx(sum(r.cost_terms.values()), rel=1e-12)
    # pixels from the NumPy camera
    assert np.allclose(r.pixel_error, pixel_errors(cfg, tr, P), atol=1e-9)
    assert np.allclose(r.pixels - r.pixel_error, cfg.planner.pixel_target)
    assert np.linalg.norm(r.pixel_error[-1]) < 1e-6  # the goal sees the tag at p_i


def test_ovs_beats_pbvs(cfg, problem, plans):
    """The paper's claim on the plans: OVS keeps the tag nearer p_i than PBVS."""
    x0, xg, P = problem
    start_err = np.linalg.norm(pixel_errors(cfg, plans[TF[0]].fallback, P)[0])
    for tf in TF:
        r = plans[tf]
        ovs = r.pixel_error_norm
        pbvs_poses = np.linalg.norm(pixel_errors(cfg, r.fallback, P), axis=1)
        feas = solve_feasible_pbvs(cfg, x0, xg, P, tf)
        assert feas.success
        assert np.abs(feas.pixel_error_norm[1:]).max() > 0
        # mean: clearly below the PBVS reference poses and the feasible PBVS
        assert ovs.mean() < 0.7 * pbvs_poses.mean()
        assert ovs.mean() < 0.2 * feas.pixel_error_norm.mean()
        # max: node 0 is the common start; after it OVS stays far below feasible PBVS
        assert ovs[0] == pytest.approx(start_err) and pbvs_poses.max() == pytest.approx(start_err)
        assert ovs[1:].max() < 0.25 * feas.pixel_error_norm.max()
        if tf >= 7.5:  # slow enough flights keep the tag within half the start offset
            assert ovs[1:].max() < 0.5 * start_err
        # the price: a little more thrust than the feasible PBVS (paper table II)
        rms = lambda tr: np.sqrt(np.mean(tr.u[:, 3] ** 2))
        assert rms(r.trajectory) > 0.99 * rms(feas.trajectory)


def test_warm_start_and_determinism(cfg, problem, plans):
    x0, xg, P = problem
    r0 = plans[6.6]
    r1 = solve_ovs(cfg, x0, xg, P, 6.6)
    assert np.array_equal(r1.trajectory.x, r0.trajectory.x)
    assert np.array_equal(r1.trajectory.u, r0.trajectory.u) and r1.objective == r0.objective
    # warm start from the solution (primal only): fewer iterations, same plan
    r2 = solve_ovs(cfg, x0, xg, P, 6.6, init=r0.trajectory)
    assert r2.success and r2.iterations < r0.iterations
    assert np.allclose(r2.trajectory.x, r0.trajectory.x, atol=1e-6)
    # a coarser guess is resampled onto the planner's nodes
    coarse = Trajectory(r0.trajectory.t[::5], r0.trajectory.x[::5], r0.trajectory.u[::5])
    r3 = solve_ovs(cfg, x0, xg, P, 6.6, init=coarse)
    assert r3.success and r3.objective == pytest.approx(r0.objective, rel=1e-6)


def test_external_force_changes_plan(cfg, problem, plans):
    x0, xg, P = problem
    fe = np.array([0.0, 0.0, -1.0])  # a steady downward push: more thrust needed
    r = solve_ovs(cfg, x0, xg, P, 7.5, f_ext=fe)
    assert r.success
    tr = r.trajectory
    h = 7.5 / cfg.planner.N
    d = max(np.abs(reference.rk4(cfg, tr.x[k], tr.u[k], fe, h, cfg.planner.rk4_substeps)
                   - tr.x[k + 1]).max() for k in range(tr.N))
    assert d <= 1e-8
    assert tr.u[:, 3].mean() > plans[7.5].trajectory.u[:, 3].mean() + 0.9


def test_ipopt_failure_reports_and_falls_back(cfg, problem):
    x0, xg, P = problem
    r = solve_ovs(cfg, x0, xg, P, 6.6, ipopt_options={"max_iter": 1})
    assert not r.success and r.status == "Maximum_Iterations_Exceeded"
    assert r.fallback.N == cfg.planner.N and np.allclose(r.fallback.x[-1], xg, rtol=0, atol=1e-12)
    assert np.all(np.isfinite(r.trajectory.x))


def test_build_nlp_is_cached_and_timeable(cfg, problem):
    nlp = build_nlp(cfg)
    assert build_nlp(cfg) is nlp
    x0, xg, P = problem
    p = nlp.params(xg, P, 6.6 / nlp.N)
    lbx, ubx = nlp.bounds(x0, xg)
    from tavn_gen.pbvs import interpolate
    pb = interpolate(x0, xg, 6.6, nlp.N)
    w, f, stats, dt = nlp.solve(np.clip(nlp.pack_w(pb.x, pb.u), lbx, ubx), p, lbx, ubx)
    assert stats["success"] and dt > 0 and np.isfinite(f)


@pytest.mark.parametrize("kw,words", [
    (dict(t_f=0.0), ["t_f", "[0.01, 50] s"]),
    (dict(t_f=-2.0), ["t_f", "-2.0"]),
    (dict(t_f=float("nan")), ["t_f"]),
    (dict(x0=[0.0] * 8), ["x0", "9"]),
    (dict(x0=[np.nan] + [0.0] * 8), ["x0"]),
    (dict(x_goal=[np.inf] + [0.0] * 8), ["x_goal"]),
    (dict(target_world=[1.0, 2.0]), ["target_world"]),
    (dict(f_ext=[0.0, np.nan, 0.0]), ["f_ext"]),
    (dict(target_world="behind"), ["behind the camera", "z > 0"]),
    (dict(init="guess"), ["init", "Trajectory"]),
])
def test_bad_inputs(cfg, problem, kw, words):
    x0, xg, P = problem
    args = dict(x0=x0, x_goal=xg, target_world=P, t_f=6.6)
    if kw.get("target_world") == "behind":
        # the tag 4 m behind the goal's camera
        kw = dict(target_world=xg[:3] - 4.0 * np.array([np.cos(xg[5]), np.sin(xg[5]), 0.0]))
    args.update(kw)
    with pytest.raises(PlannerError) as ei:
        solve_ovs(cfg, **args)
    assert isinstance(ei.value, ValueError)
    for w in words:
        assert w in str(ei.value), (w, str(ei.value))


@pytest.mark.compiler
@pytest.mark.slow
def test_failed_ovs_flies_the_pbvs_fallback_and_says_so(cfg):
    """Above the shortest feasible time (2.84 s here) but too short for the OVS NLP (IPOPT
    fails on it too), the flight's plan is the onboard core's PBVS interpolation, marked
    as such, instead of an error."""
    from tavn_gen.feasibility import min_tf
    from tavn_gen.flight import fly
    from tavn_gen.pbvs import interpolate
    sc = load_scenario("paper-sim")
    xg, P = sc.goal(cfg, None)
    assert min_tf(cfg, sc.x0, xg) < 3.2
    assert not solve_ovs(cfg, sc.x0, xg, P, 3.2).success
    r = fly(cfg, sc, "ovs", 3.2, seed=0)
    assert r.plan_info["solver"] == "pbvs fallback" and not r.plan_info["success"]
    assert r.plan_info["fallback_from"].startswith("C planner")
    ref = interpolate(r.plan.x[0], r.plan.x[-1], 3.2, cfg.planner.N, g=cfg.model.g)
    assert np.allclose(r.plan.x[:, :3], ref.x[:, :3]) and np.allclose(r.plan.u, ref.u)
    assert r.metrics["final_pos_err"] < 0.1        # and it flies to the goal
