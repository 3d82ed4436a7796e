"""The C planner with soft state constraints (config constraints:) against IPOPT on the
same NLP with explicit slacks (tavn_gen.planner.PlannerNLP), on paper-sim problems whose
unconstrained plan climbs through the ceiling."""
import numpy as np
import pytest

from tavn_gen import binding, codegen, reference
from tavn_gen.config import default_dict, from_dict, load_config
from tavn_gen.planner import solve_ovs
from tavn_gen.scenario import load_scenario

pytestmark = pytest.mark.compiler
Z_MIN, Z_MAX = 8.0, 15.0     # paper-sim starts at 14 m, ends at 9.4 m, climbs to 16-18 m


def _cfg(**kw):
    d = default_dict()
    d["constraints"] = kw
    return from_dict(d)


def _build(cfg, tmp_path_factory, name):
    out = tmp_path_factory.mktemp(name)
    codegen.generate(cfg, out)
    codegen.compile_library(out)
    return binding.Planner(out)


@pytest.fixture(scope="module")
def boxed(tmp_path_factory):
    cfg = _cfg(z_min=Z_MIN, z_max=Z_MAX)
    return cfg, _build(cfg, tmp_path_factory, "tavn_sc_build")


@pytest.mark.parametrize("t_f", [10.2, 7.5, 5.1])
def test_ceiling_held_and_matches_ipopt_with_slacks(boxed, t_f):
    cfg, planner = boxed
    sc = load_scenario("paper-sim")
    xg, P = sc.goal(load_config("neo"))
    free = solve_ovs(load_config("neo"), sc.x0, xg, P, t_f)
    assert free.success and free.trajectory.x[:, 2].max() > Z_MAX + 1.0   # it used to cross
    planner.reset()
    sol = planner.solve(sc.x0, xg, P, t_f)
    assert sol.status == 0, sol.message
    z = sol.x[1:, 2]
    assert z.max() <= Z_MAX + cfg.constraints.tolerance and z.min() >= Z_MIN - cfg.constraints.tolerance
    assert planner.state_violation() <= 1e-6
    ref = solve_ovs(cfg, sc.x0, xg, P, t_f)
    assert ref.success, ref.status
    assert ref.trajectory.x[1:, 2].max() <= Z_MAX + 1e-6
    assert abs(sol.objective - ref.objective) <= 1e-3 * abs(ref.objective)
    assert np.abs(sol.x[:, :3] - ref.trajectory.x[:, :3]).max() <= 1e-2
    # the plan is dynamically feasible (independent NumPy RK4) and within the input box
    h = t_f / cfg.planner.N
    d = [np.abs(reference.rk4(cfg, sol.x[k], sol.u[k], np.zeros(3), h, cfg.planner.rk4_substeps)
                - sol.x[k + 1]).max() for k in range(cfg.planner.N)]
    assert max(d) <= 1e-8
    assert np.all(sol.u >= cfg.u_min) and np.all(sol.u <= cfg.u_max)
    # the reported objective is the NLP's: eq. 4 plus the l1 penalty (zero here)
    Q, R = np.array(cfg.planner.Q), np.array(cfg.planner.R)
    f = sum(0.5 * (Q @ (sol.x[k] - sol.x[-1]) ** 2
                   + R @ (sol.u[k] - np.array(cfg.planner.u_ref)) ** 2
                   + np.sum(reference.image_residual(cfg, sol.x[k], P, cfg.planner.pixel_target) ** 2))
            for k in range(cfg.planner.N))
    viol = np.maximum(0.0, z - Z_MAX).sum() + np.maximum(0.0, Z_MIN - z).sum()
    assert sol.objective == pytest.approx(f + cfg.constraints.weight * viol, rel=1e-9)


def test_weak_penalty_violation_is_reported(tmp_path_factory):
    """A weight below the constraint's multiplier lets the plan cross: status 11, the
    violation in the statistics, the same optimum as IPOPT with the same weak penalty."""
    cfg = _cfg(z_max=Z_MAX, weight=0.5)
    planner = _build(cfg, tmp_path_factory, "tavn_sc_weak")
    sc = load_scenario("paper-sim")
    xg, P = sc.goal(load_config("neo"))
    sol = planner.solve(sc.x0, xg, P, 7.5)
    assert sol.status == binding.PLANNER_STATE_VIOLATION, sol.message
    assert "state constraint" in sol.message
    v = planner.state_violation()
    assert v == pytest.approx(sol.x[1:, 2].max() - Z_MAX, rel=1e-9)
    assert v > cfg.constraints.tolerance
    ref = solve_ovs(cfg, sc.x0, xg, P, 7.5)
    assert ref.success
    assert abs(sol.objective - ref.objective) <= 1e-3 * abs(ref.objective)
