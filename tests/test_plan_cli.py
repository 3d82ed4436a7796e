import json
import subprocess
import sys

import numpy as np
import pytest

from tavn_gen import reference
from tavn_gen.camera import Camera
from tavn_gen.config import load_config
from tavn_gen.scenario import load_scenario


def _run(*args, env=None):
    return subprocess.run([sys.executable, "-m", "tavn_gen.cli", "plan", *args],
                          capture_output=True, text=True, timeout=120, env=env)


def _check_common(doc, cfg, tf):
    s = load_scenario("paper-sim")
    N = cfg.planner.N
    prob = doc["problem"]
    assert prob["config_hash"] == cfg.hash() and prob["scenario"] == "paper-sim"
    assert prob["scenario_hash"] == s.hash()
    assert prob["t_f"] == tf and prob["N"] == N
    l1 = np.abs(np.array(prob["goal"][:3]) - s.x0[:3]).sum()
    assert prob["s_nom"] == pytest.approx(l1 / tf, rel=1e-12)
    if prob["seed"] is None:
        assert l1 == pytest.approx(20.6, rel=1e-12)
    assert np.allclose(prob["x0"], s.x0) and np.allclose(prob["target"], s.target_world)
    assert prob["weights"]["Q"] == list(cfg.planner.Q)
    assert np.allclose(prob["weights"]["H"], cfg.H.diagonal())
    t, x, u = (np.array(doc[k]) for k in ("t", "x", "u"))
    assert t.shape == (N + 1,) and x.shape == (N + 1, 9) and u.shape == (N, 4)
    assert t[-1] == pytest.approx(tf)
    assert np.allclose(x[-1], prob["goal"], atol=1e-8)
    # the pixel error at every node, recomputed with the NumPy camera
    cam = Camera.from_config(cfg)
    e = np.array([cam.project(xk, prob["target"]) for xk in x]) - cfg.planner.pixel_target
    assert np.allclose(doc["pixel_error"], e, atol=1e-9)
    n = np.linalg.norm(e, axis=1)
    assert doc["summary"]["avg_px"] == pytest.approx(n.mean())
    assert doc["summary"]["max_px"] == pytest.approx(n.max())
    return t, x, u


def test_plan_ovs_end_to_end(tmp_path):
    cfg = load_config("neo")
    out, png = tmp_path / "plan.json", tmp_path / "plan.png"
    r = _run("--tf", "7.5", "--solver", "ipopt", "--out", str(out), "--plot", str(png))
    assert r.returncode == 0, r.stderr
    assert "Solve_Succeeded" in r.stdout
    doc = json.loads(out.read_text())
    assert doc["method"] == "ovs"
    sv = doc["solver"]
    assert sv["name"] == "ipopt" and sv["success"] and sv["status"] == "Solve_Succeeded"
    assert sv["iterations"] > 0 and sv["solve_time_s"] > 0 and np.isfinite(sv["objective"])
    t, x, u = _check_common(doc, cfg, 7.5)
    # dynamics hold under the independent NumPy RK4
    h = 7.5 / cfg.planner.N
    d = max(np.abs(reference.rk4(cfg, x[k], u[k], np.zeros(3), h, cfg.planner.rk4_substeps)
                   - x[k + 1]).max() for k in range(len(u)))
    assert d <= 1e-8
    assert doc["summary"]["avg_px"] < doc["baseline"]["avg_px"]
    assert png.is_file() and png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert png.stat().st_size > 20000


def _check_dynamics(cfg, x, u, tf):
    h = tf / cfg.planner.N
    d = max(np.abs(reference.rk4(cfg, x[k], u[k], np.zeros(3), h, cfg.planner.rk4_substeps)
                   - x[k + 1]).max() for k in range(len(u)))
    assert d <= 1e-8


@pytest.mark.compiler
def test_plan_ovs_c_planner_is_the_default(tmp_path):
    """Without --solver the generated C planner plans; same objective as IPOPT on the same NLP."""
    from tavn_gen.planner import solve_ovs
    cfg = load_config("neo")
    out = tmp_path / "plan.json"
    r = _run("--tf", "6.6", "--seed", "4", "--out", str(out))
    assert r.returncode == 0, r.stderr
    assert "note" not in r.stderr
    doc = json.loads(out.read_text())
    assert doc["method"] == "ovs"
    sv = doc["solver"]
    assert sv["name"] == "c" and sv["success"] and sv["status"] == "success"
    assert "note" not in sv and not sv["fallback_used"]
    assert 0 < sv["iterations"] <= cfg.planner.max_iter and 0 < sv["solve_time_s"] < 1.0
    t, x, u = _check_common(doc, cfg, 6.6)
    _check_dynamics(cfg, x, u, 6.6)
    assert np.all(u >= cfg.u_min) and np.all(u <= cfg.u_max)
    xg, P = load_scenario("paper-sim").goal(cfg, np.random.default_rng(4))
    ref = solve_ovs(cfg, load_scenario("paper-sim").x0, xg, P, 6.6)
    assert ref.success
    assert sv["objective"] == pytest.approx(ref.objective, rel=1e-6)
    assert doc["summary"]["avg_px"] < doc["baseline"]["avg_px"]


def test_plan_falls_back_to_ipopt_without_a_compiler(tmp_path):
    """No make/compiler on PATH: IPOPT solves, and the plan and stderr say why."""
    import os
    cfg = load_config("neo")
    out = tmp_path / "plan.json"
    env = dict(os.environ, PATH=str(tmp_path / "empty"), TAVN_GEN_CACHE=str(tmp_path / "cache"))
    r = _run("--tf", "7.5", "--out", str(out), env=env)
    assert r.returncode == 0, r.stderr
    assert "note: C planner unavailable" in r.stderr and "IPOPT" in r.stderr
    doc = json.loads(out.read_text())
    sv = doc["solver"]
    assert sv["name"] == "ipopt" and sv["success"] and "C planner unavailable" in sv["note"]
    t, x, u = _check_common(doc, cfg, 7.5)
    _check_dynamics(cfg, x, u, 7.5)


def test_plan_pbvs_with_seed(tmp_path):
    cfg = load_config("neo")
    out = tmp_path / "pbvs.json"
    r = _run("--tf", "5.1", "--method", "pbvs", "--seed", "3", "--out", str(out))
    assert r.returncode == 0, r.stderr
    doc = json.loads(out.read_text())
    assert doc["method"] == "pbvs" and doc["solver"]["name"] == "interpolation"
    assert doc["problem"]["seed"] == 3
    t, x, u = _check_common(doc, cfg, 5.1)
    # the detected goal carries the seeded detection noise
    xg, _ = load_scenario("paper-sim").goal(cfg, np.random.default_rng(3))
    assert np.allclose(doc["problem"]["goal"][:5], xg[:5], atol=1e-12)
    assert not np.allclose(xg[:3], [6.0, 2.0, 9.4], atol=1e-3)
    assert np.allclose(u, [0, 0, (x[-1, 5] - x[0, 5]) / 5.1, cfg.model.g], atol=1e-12)


@pytest.mark.parametrize("args,code,words", [
    (["--tf", "0"], 2, ["--tf", "[0.01, 50]"]),
    (["--tf", "-3"], 2, ["--tf", "-3.0"]),
    (["--tf", "nan"], 2, ["--tf"]),
    (["--tf", "5", "--scenario", "no-such"], 2, ["scenario", "no-such"]),
    (["--tf", "5", "--method", "ibvs"], 2, ["--method", "ibvs"]),
    (["--tf", "5", "--solver", "acados"], 2, ["--solver", "acados"]),
    # below the shortest feasible time of the move (tavn_gen.feasibility.min_tf: 2.84 s)
    (["--tf", "2.5"], 2, ["--tf = 2.5 s", "shortest feasible time", "2.84 s"]),
])
def test_plan_bad_arguments(tmp_path, args, code, words):
    r = _run(*args, "--out", str(tmp_path / "x.json"))
    assert r.returncode == code
    err = r.stderr.strip().splitlines()
    assert err and all(w in err[-1] for w in words), r.stderr
    assert not (tmp_path / "x.json").exists()
