"""Closed-loop flights through the onboard core (``flight.fly``: firmware_host/tavn_onboard.c
calls the planner and the tracker) with a floor and a ceiling in the config: the flown
(true, plant) altitude stays between them within the tolerance where the flight without
the block crosses them.  OVS: planner and tracker both hold the band; PBVS: the
interpolated references run through the floor and the tracker alone holds it."""
import numpy as np
import pytest

from tavn_gen import binding, codegen, flight
from tavn_gen.config import default_dict, from_dict
from tavn_gen.scenario import load_scenario

pytestmark = [pytest.mark.compiler, pytest.mark.slow]


def _build(tmp_path_factory, name, **constraints):
    d = default_dict()
    d["constraints"] = constraints
    cfg = from_dict(d)
    out = tmp_path_factory.mktemp(name)
    codegen.generate(cfg, out)
    codegen.compile_library(out)
    return cfg, out


@pytest.fixture(scope="module")
def band(tmp_path_factory):
    return _build(tmp_path_factory, "band", z_min=8.0, z_max=15.0)


@pytest.fixture(scope="module")
def floor(tmp_path_factory):
    return _build(tmp_path_factory, "floor", z_min=9.8)


def _statuses_ok(r):
    """Every tick a success or a reported violation of the *plan* (never an error)."""
    assert set(np.unique(r.status)) <= {0, binding.TRACKER_STATE_VIOLATION}, r.status_counts


@pytest.mark.parametrize("t_f", [10.2, 5.1])
def test_ovs_flight_stays_between_the_floor_and_the_ceiling(cfg, neo_build, band, t_f):
    sc = load_scenario("paper-sim")
    free = flight.fly(cfg, sc, "ovs", t_f, lib=neo_build)
    assert free.x_true[:, 2].max() > 16.0            # the unconstrained flight climbs through
    cfg_b, lib_b = band
    r = flight.fly(cfg_b, sc, "ovs", t_f, lib=lib_b)
    tol = cfg_b.constraints.tolerance
    z = r.x_true[:, 2]
    assert z.max() <= 15.0 + tol and z.min() >= 8.0 - tol, (z.min(), z.max())
    assert r.plan_info["solver"] == "c" and r.plan_info["success"]
    assert r.metrics["final_pos_err"] < 0.05
    _statuses_ok(r)


@pytest.mark.parametrize("scenario", ["paper-sim", "windy"])
def test_pbvs_flight_holds_a_floor_its_references_cross(cfg, neo_build, floor, scenario):
    """The PBVS references descend to the goal at 9.39 m, 0.41 m below the floor (no
    planner: the tracker alone holds it), in windy also through 1 m/s gusts."""
    sc = load_scenario(scenario)
    free = flight.fly(cfg, sc, "pbvs", 7.5, lib=neo_build)
    assert free.x_true[:, 2].min() < 9.8 - 0.3
    cfg_f, lib_f = floor
    r = flight.fly(cfg_f, sc, "pbvs", 7.5, lib=lib_f)
    z = r.x_true[:, 2]
    assert z.min() >= 9.8 - cfg_f.constraints.tolerance, z.min()
    assert abs(z[-1] - 9.8) <= 0.02                   # it waits on the floor above the goal
    _statuses_ok(r)
