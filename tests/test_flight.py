"""Short closed-loop flights of each method with the compiled tracker, and the experiment
machinery on 1 trial × 1 t_f (a 2 m hop in 3 s to the paper-sim goal)."""
import json
import math

import numpy as np
import pytest

from tavn_gen import codegen
from tavn_gen.config import ConfigError
from tavn_gen.experiment import run_experiment, write_results
from tavn_gen.detection import detected_target
from tavn_gen.flight import FlightError, fly, load_controllers
from tavn_gen.flightlog import read_mcap
from tavn_gen.report import experiment_figures, format_tables
from tavn_gen.scenario import from_dict

pytestmark = [pytest.mark.compiler, pytest.mark.slow]


@pytest.fixture(scope="module")
def lib(cfg, tmp_path_factory):
    out = tmp_path_factory.mktemp("gen")
    codegen.generate(cfg, out)
    return codegen.compile_library(out)


@pytest.fixture(scope="module")
def hop(hop_dict):
    """paper-sim with the start 2 m short of the goal (level, facing the tag)."""
    return from_dict(hop_dict(extra_time=1.0, t_f_values=[3.0], trials=1))


@pytest.mark.parametrize("method", ["ovs", "pbvs"])
def test_short_flight_reaches_goal(cfg, lib, hop, method, tmp_path):
    tr, _ = load_controllers(cfg, lib)
    log = tmp_path / f"{method}.mcap"
    r = fly(cfg, hop, method, 3.0, seed=3, tracker=tr, log=log)
    m = r.metrics
    assert r.t.size == round(4.0 / cfg.observer.dt) + 1
    assert m["final_pos_err"] < 0.05 and m["final_yaw_err"] < math.radians(2)
    assert m["tracker_failures"] == 0 and r.status_counts == {"success": r.t.size}
    assert m["in_view_frac"] == 1.0 and m["n_behind"] == 0
    assert 0.0 < m["avg_px"] < m["max_px"] < 200.0
    assert 9.0 < m["rms_thrust"] < 11.0
    assert np.all(np.abs(r.u) <= np.maximum(np.abs(cfg.u_min), np.abs(cfg.u_max)) + 1e-12)
    # the detected goal differs from the true one by the detection noise, and the planner
    # was given the tag that goal implies
    assert 0.0 < np.linalg.norm(r.x_goal[:3] - r.x_goal_true[:3]) < 0.5
    assert np.allclose(r.target_detected, detected_target(cfg, r.x_goal, hop.desired_view))
    # the observer sees the plant's unmodelled forces but stays bounded
    assert np.all(np.linalg.norm(r.f_ext, axis=1) <= cfg.observer.f_max + 1e-12)
    msgs = read_mcap(log)
    assert len(msgs["/pose"]) == r.t.size and len(msgs["/plan"]) == 1
    assert log.with_suffix(".csv").read_text().count("\n") == r.t.size + 1
    # deterministic: the same seed flies the same flight
    r2 = fly(cfg, hop, method, 3.0, seed=3, tracker=tr)
    assert np.array_equal(r.x_true, r2.x_true) and np.array_equal(r.u, r2.u)


def test_bad_inputs(cfg, lib, hop):
    tr, _ = load_controllers(cfg, lib)
    with pytest.raises(FlightError, match="method"):
        fly(cfg, hop, "ibvs", 2.0, tracker=tr)
    with pytest.raises(ConfigError, match=r"t_f = -1.0 is out of range; allowed \[0.01, 50\] s"):
        fly(cfg, hop, "pbvs", -1.0, tracker=tr)


def test_experiment_machinery(cfg, lib, hop, tmp_path):
    res = run_experiment(cfg, hop, trials=1, jobs=2, lib=lib, progress=False)
    assert [(r["method"], r["t_f"], r["trials"]) for r in res["runs"]] == [("ovs", 3.0, 1),
                                                                          ("pbvs", 3.0, 1)]
    for r in res["runs"]:
        assert r["per_trial"][0]["seed"] == 0
        assert r["final_pos_err"] < 0.05 and r["tracker_failures"] == 0
        assert r["s_nom"] == pytest.approx(hop.nominal_speed(hop.nominal_goal(cfg), 3.0))
        for k in ("avg_px", "max_px", "avg_px_x", "avg_px_y", "rms_thrust", "rms_roll_deg",
                  "rms_pitch_deg", "rms_yawrate", "in_view_frac", "final_pos_err",
                  "final_yaw_err", "tracker_failures", "step_us_median", "step_us_p99"):
            assert r[k] == r["per_trial"][0][k]     # mean over one trial = the trial
    path = write_results(res, tmp_path)
    back = json.loads(path.read_text())
    assert back["runs"][0]["method"] == "ovs" and "per_trial" in back["runs"][1]
    text = format_tables(res)
    assert "Table I" in text and "Table II" in text and "  3.0" in text
    files = experiment_figures(res, tmp_path, tf_compare=3.0)
    assert [f.name for f in files] == ["pixel_error_ovs_vs_pbvs.png", "pixel_error_ovs_speeds.png",
                                       "trajectories_3d.png"]
    assert all(f.stat().st_size > 1000 for f in files)
    # the same seed gives OVS and PBVS the same detected goal in a trial
    r_o = fly(cfg, hop, "ovs", 3.0, seed=0, lib=lib)
    r_p = fly(cfg, hop, "pbvs", 3.0, seed=0, lib=lib)
    assert np.array_equal(r_o.x_goal, r_p.x_goal)
    assert r_o.metrics["avg_px"] == pytest.approx(res["runs"][0]["avg_px"], rel=1e-12)
