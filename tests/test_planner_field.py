"""The generated C planner against IPOPT on random field problems (starts from any side,
the target possibly behind the camera: ``bench_planner.field_problem``) for the three
shipped vehicles: neo, the tight quadrotor (quad) and the light fast vehicle (light).

On every problem IPOPT solves, the cold C solve must converge to a KKT point of the same
NLP: objective within 0.1 % of IPOPT's or lower, RK4 defects (re-simulated in NumPy)
<= 1e-8, x_N at the goal to 1e-6, inputs inside the box.  The first 6 problems of the
seed are used per config (IPOPT solves 4, 4 and 5 of them: 13 comparisons); `tavn-gen bench planner --random N
--generator field --config C` runs the same comparison on N problems."""
import pytest

from tavn_gen import binding, codegen
from tavn_gen.bench_planner import outcome, random_problems
from tavn_gen.config import load_config
from tavn_gen.planner import solve_ovs

from plan_checks import assert_feasible_plan

pytestmark = pytest.mark.compiler

CONFIGS = ("neo", "quad", "light")
N_PROBLEMS = 6


def _planner(name, tmp_path_factory, neo_build):
    """(config, Planner) of a shipped vehicle (neo: the session's build)."""
    cfg = load_config(name)
    if name == "neo":
        out = neo_build
    else:
        out = tmp_path_factory.getbasetemp() / f"tavn_{name}_build"
        if not (out / "libtavn.so").is_file():
            codegen.generate(cfg, out)
            codegen.compile_library(out)
    return cfg, binding.Planner(out)


@pytest.fixture(scope="module", params=CONFIGS)
def vehicle(request, tmp_path_factory, neo_build):
    """(config, Planner) for each shipped vehicle."""
    return _planner(request.param, tmp_path_factory, neo_build)


def _is_kkt_point_no_worse_than_ipopt(cfg, sol, ref, x0, xg):
    assert sol.status == 0, sol.message
    assert sol.objective <= ref.objective + 1e-3 * abs(ref.objective)
    assert_feasible_plan(cfg, sol, x0, xg, ref.trajectory.t[-1] / cfg.planner.N)


def test_field_problems_c_solves_what_ipopt_solves(vehicle):
    cfg, planner = vehicle
    solved = 0
    for x0, xg, P, t_f in random_problems(cfg, N_PROBLEMS, seed=2026, generator="field"):
        ref = solve_ovs(cfg, x0, xg, P, t_f)
        planner.reset()
        sol = planner.solve(x0, xg, P, t_f)
        if not ref.success:
            continue
        _is_kkt_point_no_worse_than_ipopt(cfg, sol, ref, x0, xg)
        solved += 1
    assert solved >= N_PROBLEMS // 2   # the seed's problems are mostly solvable


# Field problems (seed 1 of `bench planner --random 200 --generator field`) that IPOPT
# solves and the C planner failed before its Newton step on the settled active set and
# its rollout line search (cut short after 150 SQP iterations: linear convergence with a
# blended Hessian, or a line search crawling at steps of 1/16-1/32).
FORMERLY_FAILED = {
    "neo": (49, 56, 60, 72, 94, 123, 136, 147, 148, 153),
    "quad": (25, 43, 60, 72, 94, 98, 107, 121, 123, 155),
    "light": (17, 50, 56, 59, 60, 94, 99, 110, 123, 141, 148, 155, 167, 171, 179, 186),
}


def test_field_problems_c_used_to_fail(vehicle):
    """Each formerly failing problem: IPOPT solves it and the cold C solve converges to a
    KKT point of the same NLP no worse than IPOPT's (as above)."""
    cfg, planner = vehicle
    cases = random_problems(cfg, 200, seed=1, generator="field")
    for i in FORMERLY_FAILED[cfg.name]:
        x0, xg, P, t_f = cases[i]
        ref = solve_ovs(cfg, x0, xg, P, t_f)
        assert ref.success, f"problem {i}: IPOPT {ref.status}"
        planner.reset()
        _is_kkt_point_no_worse_than_ipopt(cfg, planner.solve(x0, xg, P, t_f), ref, x0, xg)


def _field_problem_solved(name, i, tmp_path_factory, neo_build, fresh=False, seed=1,
                          generator="field"):
    """(C solution, IPOPT's) of problem i of the generator (field unless given; seed 1
    unless given, n = 200) for vehicle name, cold (fresh: by a new planner, with no
    earlier solution to time-scale); IPOPT must solve it and C converge to a KKT point no
    worse than IPOPT's."""
    cfg, planner = _planner(name, tmp_path_factory, neo_build)
    x0, xg, P, t_f = random_problems(cfg, 200, seed=seed, generator=generator)[i]
    ref = solve_ovs(cfg, x0, xg, P, t_f)
    assert ref.success, f"problem {i}: IPOPT {ref.status}"
    if fresh:
        planner = binding.Planner(planner.L)
    planner.reset()
    sol = planner.solve(x0, xg, P, t_f)
    _is_kkt_point_no_worse_than_ipopt(cfg, sol, ref, x0, xg)
    return sol, ref


# Field problems (seed 1, n = 200) where the C planner reached IPOPT's optimum and then
# spent the rest of its 150-iteration budget on line searches that could not measure a
# decrease (the exact-Hessian step's predicted decrease 2e-14 / 2e-16 of the objective,
# below its rounding; the KKT residual in the Hessian's scale 60x / 3x the tolerance).
AT_OPTIMUM_BELOW_ROUNDING = (("quad", 153), ("light", 119))


@pytest.mark.parametrize("name, i", AT_OPTIMUM_BELOW_ROUNDING)
def test_field_problems_converge_at_the_precision_of_the_objective(name, i, tmp_path_factory,
                                                                   neo_build):
    """Each of them: the cold C solve ends converged (status OK, not cut short) at a KKT
    point no worse than IPOPT's, with the same objective to 1e-6 (relative)."""
    sol, ref = _field_problem_solved(name, i, tmp_path_factory, neo_build)
    assert abs(sol.objective - ref.objective) <= 1e-6 * abs(ref.objective), (sol.objective,
                                                                             ref.objective)
    assert sol.iterations < 150, sol.iterations


# Field problems (seed 1, n = 200) that crawled through blended Newton steps at a
# feasible iterate (θ = 0.25, the KKT residual falling ~0.85x per step) while the exact
# QP's step was rejected each time: 59 / 40, 79 / 61, 104 / 46 SQP iterations (neo, quad,
# light) before the planner tried the exact Newton step on the settled active set after
# such a rejection; 14-23 after.
LINEAR_WHILE_BLENDED = (("neo", 37), ("neo", 167), ("quad", 59), ("quad", 119),
                        ("light", 119), ("light", 155))


@pytest.mark.parametrize("name, i", LINEAR_WHILE_BLENDED)
def test_field_problems_take_the_exact_step_after_a_rejected_one(name, i, tmp_path_factory,
                                                                 neo_build):
    """Each of them: IPOPT solves it and the cold C solve converges to a KKT point no
    worse than IPOPT's within 30 SQP iterations."""
    sol, _ = _field_problem_solved(name, i, tmp_path_factory, neo_build)
    assert sol.iterations <= 30, sol.iterations


# Field problems (seed 1, n = 200) whose Newton QPs (exact or blended Hessian) took the
# method of multipliers (30-330 factorisations each) after the interior point had
# converged to a bound set the exact active set did not confirm, and whose steps the SQP
# then mostly rejected: 1680 and 1808 QP iterations in all (light) before the blend
# stayed for a backed-off number of iterations after such a QP; 763, 688 and 428 (quad
# #89) after that; 114, 152 and 157 since such a QP ends as not convex
# (tavn_qp.nonconvex) without the multipliers.
NONCONVEX_NEWTON_QPS = (("light", 106), ("light", 140), ("quad", 89))


@pytest.mark.parametrize("name, i", NONCONVEX_NEWTON_QPS)
def test_field_problems_end_nonconvex_newton_qps_without_the_multipliers(
        name, i, tmp_path_factory, neo_build):
    """Each of them: IPOPT solves it and a fresh C planner converges to a KKT point no
    worse than IPOPT's in at most 250 QP iterations."""
    sol, _ = _field_problem_solved(name, i, tmp_path_factory, neo_build, fresh=True)
    assert sol.qp_iterations <= 250, sol.qp_iterations


# Field problems that IPOPT solves and only a planner with an earlier solution (or none)
# solved, as (vehicle, problem, seed):
# - seed 1, quad #17: every cold start ended at an infeasible iterate with no step
#   descending the merit (the terminal gap 0.68 m, out of reach of the linearisations
#   there); the planner that had just solved #16 solved it from that solution
#   time-scaled (start 4), a fresh one failed.  A feasibility restoration (least input
#   change onto the linearised goal, its least squares where out of reach) now takes the
#   iterate back to feasibility, and the SQP resumes from there.
# - seed 2, quad #22: the first Gauss-Newton QP, at a start with the target far off the
#   image (objective ~3e8), was reported unreachable: its interior point, started with
#   bound multipliers ~1e4x too small, took 25 short steps and was converging at its cap
#   of 30 iterations; every start then stalled.  The interior point now runs on while it
#   converges.
SOLVED_BY_A_FRESH_PLANNER = (("quad", 17, 1), ("quad", 22, 2))


@pytest.mark.parametrize("name, i, seed", SOLVED_BY_A_FRESH_PLANNER)
def test_field_problems_solved_by_a_fresh_planner(name, i, seed, tmp_path_factory,
                                                  neo_build):
    """Each of them: IPOPT solves it and a fresh C planner converges to a KKT point no
    worse than IPOPT's."""
    _field_problem_solved(name, i, tmp_path_factory, neo_build, fresh=True, seed=seed)


# Field problems (seed 1, n = 200) that neither solver solves: t_f at 0.93-1.07x the
# estimated minimum, the goal out of reach of the linearisations.  Before the elastic QP
# came first after an out-of-reach step, every SQP iteration ran the terminal-mode
# interior point to its cap of 30 first: 37-60 QP iterations per SQP iteration (6-12
# after).
OUT_OF_REACH = (("neo", 57), ("neo", 110), ("quad", 178), ("quad", 57))


@pytest.mark.parametrize("name, i", OUT_OF_REACH)
def test_field_problems_out_of_reach_end_without_the_terminal_qps(name, i, tmp_path_factory,
                                                                  neo_build):
    """Each of them: IPOPT fails, the C planner (a fresh one: no earlier solution to
    time-scale) fails too, in at most 15 QP iterations per SQP iteration."""
    cfg, planner = _planner(name, tmp_path_factory, neo_build)
    x0, xg, P, t_f = random_problems(cfg, 200, seed=1, generator="field")[i]
    assert not solve_ovs(cfg, x0, xg, P, t_f).success
    sol = binding.Planner(planner.L).solve(x0, xg, P, t_f)
    assert sol.status != binding.OK
    assert sol.qp_iterations <= 15 * sol.iterations, (sol.qp_iterations, sol.iterations)


@pytest.mark.parametrize("ref_ok, ref_f, status, f, expected", [
    (True, 1000.0, binding.OK, 1000.5, "same"),             # 0.05 % apart
    (True, 1000.0, binding.OK, 990.0, "lower"),
    (True, 1000.0, binding.OK, 1002.0, "higher"),            # 0.2 % above
    (True, 1000.0, binding.PLANNER_CUT_SHORT, 1000.9, "only_c_cut_short_at_optimum"),
    (True, 1000.0, binding.PLANNER_CUT_SHORT, 1001.1, "only_c_failed"),
    (True, 1000.0, binding.PLANNER_CUT_SHORT_FALLBACK, 1000.0, "only_c_failed"),
    (True, 1000.0, 7, 1000.0, "only_c_failed"),               # line search: no plan kept
    (False, 1000.0, binding.OK, 1000.0, "only_ipopt_failed"),
    (False, 1000.0, binding.PLANNER_CUT_SHORT, 1000.0, "both_failed"),
])
def test_bench_outcome_classifies_against_ipopt(ref_ok, ref_f, status, f, expected):
    """The bench's classification (bench_planner.outcome): a cut-short C solve counts as a
    failure, set apart only when its stored best feasible iterate is at IPOPT's optimum."""
    assert outcome(ref_ok, ref_f, status, f) == expected


# Bench problems (seed 1 of `bench planner --random 200 --config light`) where full
# exact-Newton steps with the Hessian of the halved RK4 substeps converged only linearly
# (KKT ratio ~0.95 per step): 122, 80 and 50 SQP iterations before the planner switched
# such solves to the model's own substeps (19, 51 and 28 after).
LINEAR_WITH_HALVED_HESSIAN = (176, 146, 155)


def test_light_bench_problems_converge_superlinearly_again(tmp_path_factory):
    """Each of them: IPOPT solves it and the cold C solve converges to a KKT point of the
    same NLP no worse than IPOPT's within 60 SQP iterations."""
    cfg = load_config("light")
    out = tmp_path_factory.getbasetemp() / "tavn_light_build"
    if not (out / "libtavn.so").is_file():
        codegen.generate(cfg, out)
        codegen.compile_library(out)
    planner = binding.Planner(out)
    cases = random_problems(cfg, 200, seed=1)
    for i in LINEAR_WITH_HALVED_HESSIAN:
        x0, xg, P, t_f = cases[i]
        ref = solve_ovs(cfg, x0, xg, P, t_f)
        assert ref.success, f"problem {i}: IPOPT {ref.status}"
        planner.reset()
        sol = planner.solve(x0, xg, P, t_f)
        _is_kkt_point_no_worse_than_ipopt(cfg, sol, ref, x0, xg)
        assert sol.iterations <= 60, (i, sol.iterations)


# Bench problems (seed 1 of `bench planner --random 200`) whose blended Newton steps
# crawled near a feasible iterate while the exact Hessian was not convex: with the blend's
# weight quartered per failed QP (theta = 0.25 most of the way) they took 69, 39 and 38
# (light) and 39 (quad) SQP iterations; with the finer factor 0.7 near feasibility 37, 24,
# 27 and 27.
BLENDED_CRAWLS = (("light", 125, 50), ("light", 1, 30), ("light", 146, 32), ("quad", 197, 32))


@pytest.mark.parametrize("name, i, max_iter", BLENDED_CRAWLS)
def test_bench_problems_near_feasibility_keep_the_largest_convex_blend(name, i, max_iter,
                                                                       tmp_path_factory,
                                                                       neo_build):
    """Each of them: IPOPT solves it and a fresh C planner converges to a KKT point of the
    same NLP no worse than IPOPT's within max_iter SQP iterations (below the count with
    the quartered blend)."""
    sol, _ = _field_problem_solved(name, i, tmp_path_factory, neo_build, fresh=True,
                                   generator="bench")
    assert sol.iterations <= max_iter, (i, sol.iterations)


# Field problems (generator seed, index) whose steps, from nearly feasible iterates, were
# cut by the line search to 1/4 and below iteration after iteration (the rolled-out full
# step's terminal miss growing ~quadratically with the step): cut short at the budget of
# 150 SQP iterations (light seed 3 #40, quad seed 2 #60) or 148 (light seed 2 #161), where
# IPOPT converges in 27-34.  The rolled-out full step after three such steps, taken
# without the merit test, leads out of the crawl: 42, 79 and 30 iterations.
CRAWLS = (("light", 3, 40, 60), ("quad", 2, 60, 110), ("light", 2, 161, 60))


@pytest.mark.parametrize("name, seed, i, max_iter", CRAWLS)
def test_field_crawls_end_by_a_nonmonotone_full_step(name, seed, i, max_iter,
                                                     tmp_path_factory, neo_build):
    """Each of them: IPOPT solves it and a fresh C planner converges (not cut short) to a
    KKT point of the same NLP no worse than IPOPT's within max_iter SQP iterations."""
    sol, _ = _field_problem_solved(name, i, tmp_path_factory, neo_build, fresh=True,
                                   seed=seed)
    assert sol.status == 0 and sol.iterations <= max_iter, (i, sol.status, sol.iterations)


def test_field_problem_near_min_tf_restores_feasibility_from_the_start(tmp_path_factory,
                                                                       neo_build):
    """Quad field problem (seed 2) #149, t_f 1.86 s against min_tf 1.65 s: every start's
    SQP ended in a line search at an infeasible iterate (max defect ~0.95) whose image
    cost was a third of IPOPT's optimum, and the restoration from there found the goal
    out of reach.  With the last start (the cold start restored to feasibility first) a
    fresh C planner converges to a KKT point no worse than IPOPT's."""
    sol, _ = _field_problem_solved("quad", 149, tmp_path_factory, neo_build, fresh=True,
                                     seed=2)
    assert sol.status == 0, sol.status


@pytest.mark.parametrize("budget", [52, 60])
def test_budget_ending_in_the_last_restoration_reports_cut_short(budget, tmp_path_factory,
                                                                 neo_build):
    """The same problem with a budget that ends while the last start restores feasibility
    (the earlier starts take ~50 iterations): the solve reports that it was cut short (its
    best feasible iterate, or the PBVS poses when it has none), not a line-search failure,
    and keeps to the budget."""
    cfg, planner = _planner("quad", tmp_path_factory, neo_build)
    x0, xg, P, t_f = random_problems(cfg, 200, seed=2, generator="field")[149]
    fresh = binding.Planner(planner.L)
    fresh.set_budget(budget)
    sol = fresh.solve(x0, xg, P, t_f)
    assert sol.status in (binding.PLANNER_CUT_SHORT, binding.PLANNER_CUT_SHORT_FALLBACK), \
        sol.status
    assert sol.iterations <= budget, sol.iterations


def test_solve_after_reset_is_the_fresh_planners(vehicle):
    """A solve after tavn_planner_reset, following other solves, gives what a freshly
    initialised planner gives (status, iterations, objective and trajectory, bit for bit)
    wherever the fresh one converges: the reset clears the QP's workspace, so an earlier
    problem's active sets and interior-point multipliers cannot steer the next (quad seed-1
    field #31 after #30 took 25 SQP iterations instead of 14 before)."""
    cfg, planner = vehicle
    cases = random_problems(cfg, 36, seed=1, generator="field")
    compared = 0
    for x0, xg, P, t_f in cases[24:]:
        planner.reset()
        a = planner.solve(x0, xg, P, t_f)
        fresh = binding.Planner(planner.L)
        b = fresh.solve(x0, xg, P, t_f)
        if b.status != 0:
            continue   # a failed cold solve may go on to start 4, the last solution
        assert (a.status, a.iterations, a.objective) == (b.status, b.iterations, b.objective)
        assert (a.x == b.x).all() and (a.u == b.u).all()
        compared += 1
    assert compared >= 8
