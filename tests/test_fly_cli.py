"""`tavn-gen fly` on a user's scenario file, end to end (a subprocess, as a user runs it)."""
import json
import subprocess
import sys

import pytest
import yaml

from tavn_gen.scenario import default_dict

pytestmark = [pytest.mark.compiler, pytest.mark.slow]


def _cli(*args, cwd):
    return subprocess.run([sys.executable, "-m", "tavn_gen.cli", *args], capture_output=True,
                          text=True, cwd=cwd)


def test_fly_user_scenario_with_wind(neo_build, tmp_path):
    d = default_dict("paper-sim")
    d.update(name="windy-hop", start=[5.0, -1.0, 9.0, 0.0, 0.0, 1.2, 0.0, 0.0, 0.0],
             extra_time=2.0, t_f_values=[3.5], trials=1)
    d["wind"] = {"mean": [1.5, 0.0, 0.0], "gust_std": 0.5, "gust_tau": 2.0}
    d["external_force"] = {"constant": [0.0, 1.0, 0.0], "gust_std": 0.2, "gust_tau": 1.0}
    sc = tmp_path / "windy.yaml"
    sc.write_text(yaml.safe_dump(d))
    out = tmp_path / "flight.json"
    r = _cli("fly", "--scenario", str(sc), "--method", "ovs", "--tf", "3.5", "--seed", "4",
             "--lib", str(neo_build), "--json", str(out), "--log", str(tmp_path / "f.mcap"),
             "--plot", str(tmp_path / "plots"), cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    s = json.loads(out.read_text())
    assert s["plan"]["solver"] == "c" and s["plan"]["success"]
    assert s["metrics"]["final_pos_err"] < 0.2 and s["metrics"]["tracker_failures"] == 0
    assert (tmp_path / "f.csv").is_file() and (tmp_path / "f.mcap").stat().st_size > 1000
    assert any((tmp_path / "plots").glob("*.png"))


def test_fly_bad_scenario_is_one_line_exit_2(tmp_path):
    d = default_dict("paper-sim")
    d["desired_view"] = [0.0, 0.0, -4.0]
    sc = tmp_path / "bad.yaml"
    sc.write_text(yaml.safe_dump(d))
    r = _cli("fly", "--scenario", str(sc), cwd=tmp_path)
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "desired_view" in lines[0]


@pytest.mark.parametrize("cmd", [["fly", "--method", "ovs", "--tf", "1.5"],
                                 ["experiment", "--tf", "5.1", "1.5", "--trials", "1"]])
def test_t_f_below_the_shortest_feasible_time_is_one_line_exit_2(tmp_path, cmd):
    """fly/experiment refuse a t_f below tavn_gen.feasibility.min_tf (quad: about 3.3 s for
    paper-sim; the figure itself is checked against the C planner's in test_planner_c)
    before any flight, naming the figure."""
    from tavn_gen.config import load_config
    from tavn_gen.feasibility import min_tf
    from tavn_gen.scenario import load_scenario
    cfg, sc = load_config("quad"), load_scenario("paper-sim")
    t_min = min_tf(cfg, sc.x0, sc.goal(cfg, None)[0])
    assert 3.0 < t_min < 3.5
    r = _cli(*cmd, "--config", "quad", cwd=tmp_path)
    assert r.returncode == 2, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "1.5 s" in lines[0] and f"{t_min:.2f} s" in lines[0], r.stderr
