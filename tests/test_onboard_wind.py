"""Issue 14 items 1 and 2 in the onboard core (firmware_host/tavn_onboard), against the
NumPy oracle of goal.py: the equilibrium attitude that holds f_ext, the wind-aware eq. 3
goal by round trip (from the goal, at its attitude, the tag projects to p_i), the switch
``onboard.wind_aware_goal`` through a re-planned windy flight (the goal and the planner's
f_ext are the observer's), and the perception-aware target the core feeds the tracker."""
import ctypes

import numpy as np
import pytest

from tavn_gen import binding, codegen
from tavn_gen.binding import Onboard
from tavn_gen.config import ConfigError, default_dict, from_dict
from tavn_gen.goal import equilibrium_attitude, goal_pose, goal_state, wind_aware_goal
from tavn_gen.planner import solve_ovs
from tavn_gen.rotations import wrap_angle

pytestmark = pytest.mark.compiler

VIEW = np.array([0.0, 0.0, 4.0])
D = ctypes.POINTER(ctypes.c_double)


def _build(tmp_path_factory, name, **changes):
    d = default_dict()
    for block, kv in changes.items():
        d[block].update(kv)
    cfg = from_dict(d)
    out = tmp_path_factory.mktemp(name)
    codegen.generate(cfg, out)
    codegen.compile_library(out, make_args=(
        "CFLAGS=-std=c99 -O2 -fno-math-errno -Wall -Wextra -Wpedantic -Werror",))
    return cfg, binding.Library(out)


def test_equilibrium_attitude_equals_numpy(cfg, onb, rng):
    """200 random forces, yaws and velocities (a third at rest: closed form; else Newton
    with the drag): the C attitude and thrust equal goal.equilibrium_attitude."""
    worst = 0.0
    for i in range(200):
        f = rng.uniform(-3.0, 3.0, 3)
        yaw = rng.uniform(-4.0, 4.0)
        v = np.zeros(3) if i % 3 == 0 else rng.uniform(-3.0, 3.0, 3)
        st, roll, pitch, T = onb.equilibrium(f, yaw, v)
        assert st == 0
        ref = np.array(equilibrium_attitude(cfg.model, f, yaw, v))
        worst = max(worst, np.abs(np.array([roll, pitch, T]) - ref).max())
    assert worst <= 1e-9
    # the headwind of windy (f_ext along -y, vehicle facing +y): nose down, no roll
    st, roll, pitch, T = onb.equilibrium([0.0, -0.5, 0.0], np.pi / 2, np.zeros(3))
    assert st == 0 and pitch > 0.04 and abs(roll) < 1e-12 and T > cfg.model.g


def test_equilibrium_refuses_what_no_thrust_holds(cfg, onb):
    st, *_ = onb.equilibrium([0.0, 0.0, cfg.model.g + 0.1], 0.0, np.zeros(3))
    assert st == binding.ERR_ARGUMENT
    with pytest.raises(ValueError):
        equilibrium_attitude(cfg.model, [0.0, 0.0, cfg.model.g + 0.1], 0.0)
    st, *_ = onb.equilibrium([np.nan, 0.0, 0.0], 0.0, np.zeros(3))
    assert st == binding.ERR_NONFINITE_INPUT


def test_wind_aware_goal_round_trip(cfg, cam, onb, rng):
    """From the C goal, at its equilibrium attitude, the target projects to the pixel of
    the desired view (p_i); the goal and its command equal goal.wind_aware_goal; with
    f_ext = 0 it is the level goal of tavn_onboard_goal, to the bit."""
    p_i = cam.pixel_of_view(VIEW)
    for _ in range(50):
        P = rng.uniform(-10.0, 10.0, 3)
        facing = rng.uniform(-np.pi, np.pi)
        v = rng.uniform(-0.5, 0.5, 3)
        f = rng.uniform(-2.0, 2.0, 3)
        st, g, u = onb.goal_wind(P, v, facing, 0.0, f)
        assert st == 0
        assert abs(g[3]) + abs(g[4]) > 1e-3                 # tilted
        assert np.abs(cam.project(g, P) - p_i).max() <= 1e-8
        x_ref, u_ref = wind_aware_goal(cfg, cam, P, facing, VIEW, f, v)
        assert np.abs(g - x_ref).max() <= 1e-9
        assert np.abs(u - u_ref).max() <= 1e-9
        # no force at rest: the level goal (moving, the drag alone tilts it)
        st0, g0, u0 = onb.goal_wind(P, np.zeros(3), facing, 0.0, np.zeros(3))
        level = onb.goal(P, np.zeros(3), facing, 0.0)
        assert st0 == 0 and np.array_equal(g0, level) and g0[3] == 0.0 and g0[4] == 0.0
        assert np.array_equal(u0, [0.0, 0.0, 0.0, cfg.model.g])
        p, yaw = goal_pose(cam, P, facing, VIEW)
        assert np.abs(g0 - goal_state(p, yaw)).max() <= 1e-12


def test_wind_aware_goal_beyond_the_limits_is_level(cfg, onb):
    """A force whose tilt is beyond the roll/pitch command limits: status, the level goal."""
    P, v = np.array([1.0, 2.0, 3.0]), np.zeros(3)
    st, g, u = onb.goal_wind(P, v, 0.3, 0.0, [8.0, 0.0, 0.0])
    assert st == binding.ERR_ARGUMENT
    assert np.array_equal(g, onb.goal(P, v, 0.3, 0.0))
    assert np.array_equal(u, [0.0, 0.0, 0.0, cfg.model.g])


def test_wind_aware_goal_switch_validated_and_generated(cfg):
    d = default_dict()
    d["onboard"]["wind_aware_goal"] = 2
    with pytest.raises(ConfigError, match=r"onboard\.wind_aware_goal.*\[0, 1\]"):
        from_dict(d)
    assert cfg.onboard.wind_aware_goal == 0
    assert "#define TAVN_ONBOARD_WIND_AWARE_GOAL 0\n" in codegen.render(cfg)["tavn_onboard_params.h"]
    d["onboard"]["wind_aware_goal"] = 1
    assert "#define TAVN_ONBOARD_WIND_AWARE_GOAL 1\n" in codegen.render(from_dict(d))["tavn_onboard_params.h"]


@pytest.fixture(scope="module")
def wind_lib(tmp_path_factory):
    return _build(tmp_path_factory, "wind", onboard={"wind_aware_goal": 1})


@pytest.mark.slow
def test_replanned_windy_flight_goal_at_the_observers_equilibrium(wind_lib, cam):
    """A windy flight re-planned at 1 Hz with onboard.wind_aware_goal = 1: every re-plan's
    goal is goal.wind_aware_goal for the f_ext the core recorded (the observer's, nonzero
    in the wind), the planner solved with that f_ext (IPOPT with it reaches the core's
    objective), and the flight has no tracker failures."""
    from tavn_gen.flight import fly
    from tavn_gen.scenario import load_scenario
    cfg, L = wind_lib
    onb = Onboard(L)
    sc = load_scenario("windy")
    infos = []
    real_end = onb.plan_end

    def plan_end():
        s = real_end()
        infos.append(onb.plan_info())
        return s
    onb.plan_end = plan_end
    r = fly(cfg, sc, "ovs", 6.6, seed=1, onboard=onb, replan_hz=1.0)
    solved = [i for i in infos if i["kind"] == binding.PLAN_SOLVE and not i["first"]]
    assert solved and r.metrics["tracker_failures"] == 0
    for i in solved:
        f = np.array(i["f_ext"])
        assert np.linalg.norm(f) > 0.05          # the headwind seen by the observer
        # the goal's facing is the filter's; rebuild it from the goal's yaw (psi = facing + pi)
        facing = wrap_angle(i["goal"][5] - np.pi)
        x_ref, _ = wind_aware_goal(cfg, cam, i["target_final"], facing, VIEW, f,
                                   i["target_velocity"])
        # pose and attitude (the goal's velocity adds the filter's yaw rate, not recorded)
        assert np.abs(np.array(i["goal"])[:6] - x_ref[:6]).max() <= 1e-9
        assert i["goal"][4] > 0.01                # nose down into the headwind
    # the planner had that f_ext: IPOPT on the same problem with it gives the core's
    # objective, without it another one
    for i in [i for i in solved if i["accepted"]][:2]:
        args = (cfg, np.array(i["x0"]), np.array(i["goal"]), i["target_mid"], i["remaining"])
        ref = solve_ovs(*args, f_ext=np.array(i["f_ext"]))
        calm = solve_ovs(*args, f_ext=np.zeros(3))
        assert ref.success
        assert abs(i["objective"] - ref.objective) <= 1e-6 * ref.objective
        assert abs(calm.objective - ref.objective) > 1e-3 * ref.objective
    first = [i for i in infos if i["first"]][0]
    assert np.array_equal(first["f_ext"], np.zeros(3)) or np.linalg.norm(first["f_ext"]) < 1.0


@pytest.fixture(scope="module")
def img_lib(tmp_path_factory):
    return _build(tmp_path_factory, "img", tracker={"image_weight": 2.0})


@pytest.mark.slow
def test_core_feeds_the_filtered_target_to_the_image_term(cfg, img_lib, neo_build):
    """With tracker.image_weight > 0 the core sets the tracker's target every tick to the
    filter's prediction at t (stored target == the prediction at the last tick), and the
    flown pixel error differs from the plain tracker's on the same seed; without the term
    the core sets no target."""
    from tavn_gen.flight import fly
    from tavn_gen.scenario import load_scenario
    cfg_img, L = img_lib
    onb = Onboard(L)
    sc = load_scenario("paper-sim")
    r_img = fly(cfg_img, sc, "ovs", 10.2, seed=2, onboard=onb)
    P_pred = onb.target(float(r_img.t[-1]))[0]
    P_set = onb.image_target()
    assert P_set is not None and np.array_equal(P_set, P_pred)
    plain = Onboard(neo_build)
    r = fly(cfg, sc, "ovs", 10.2, seed=2, onboard=plain)
    assert plain.image_target() is None
    assert r_img.metrics["tracker_failures"] == 0
    assert abs(r_img.metrics["avg_px"] - r.metrics["avg_px"]) > 0.1


def test_new_entry_points_reject_bad_input(onb):
    """NULL, NaN and an uninitialised struct at equilibrium, goal_wind and image_target."""
    N = ctypes.cast(None, D)
    z3, z9, z4 = (np.zeros(n) for n in (3, 9, 4))
    p = lambda a: a.ctypes.data_as(D)  # noqa: E731
    assert onb.call_raw("equilibrium", N, 0.0, p(z3), N, N, N) == binding.ERR_NULL
    assert onb.call_raw("equilibrium", p(z3), float("nan"), p(z3), N, N, N) == \
        binding.ERR_NONFINITE_INPUT
    assert onb.call_raw("goal_wind", onb.handle, p(z3), p(z3), 0.0, 0.0, p(z3), N, N) == \
        binding.ERR_NULL
    bad = np.array([0.0, np.inf, 0.0])
    assert onb.call_raw("goal_wind", onb.handle, p(z3), p(z3), 0.0, 0.0, p(bad), p(z9),
                        p(z4)) == binding.ERR_NONFINITE_INPUT
    assert onb.call_raw("goal_wind", None, p(z3), p(z3), 0.0, 0.0, p(z3), p(z9), N) == \
        binding.ERR_NULL
    raw = (ctypes.c_double * (onb.sizeof // 8 + 1))()
    assert onb.call_raw("image_target", ctypes.cast(raw, ctypes.c_void_p), p(z3)) == \
        binding.ERR_NOT_INITIALIZED
    assert onb.call_raw("image_target", onb.handle, N) == binding.ERR_NULL
    assert onb.image_target() is None          # the default build has no image term
