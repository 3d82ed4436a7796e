"""Sweeps: grid axes resolved and validated, grid points built as the loaders would build
them, every flight of a (short) sweep equal to the same flight flown on its own, the tidy
CSV round trip and the summary figure."""
import csv
import json
import subprocess
import sys

import numpy as np
import pytest

from tavn_gen.camera import Camera
from tavn_gen.config import ConfigError, default_dict as config_dict, from_dict as config_from
from tavn_gen.flight import fly, load_controllers
from tavn_gen.scenario import default_dict, from_dict
from tavn_gen.sweep import (Axis, format_summary, grid, parse_axis, point_setup, run_sweep,
                            sweep_figure, write_csv)


@pytest.fixture(scope="module")
def hop(hop_dict):
    return from_dict(hop_dict(extra_time=0.5, t_f_values=[2.0], trials=1))


def test_axis_keys_resolve_to_scenario_or_config(cfg, hop):
    assert parse_axis("wind.mean=[[0,0,0],[0,-2,0]]", cfg, hop) == \
        Axis("scenario.wind.mean", ([0, 0, 0], [0, -2, 0]))
    assert parse_axis("config.tracker.Q.0 = [40, 80]", cfg, hop) == \
        Axis("config.tracker.Q.0", (40, 80))
    assert parse_axis("observer.q_force=[1.0]", cfg, hop).key == "config.observer.q_force"
    assert parse_axis("t_f=[2, 3.5]", cfg, hop) == Axis("t_f", (2.0, 3.5))
    assert parse_axis("replan_hz=[0, 2]", cfg, hop).values == (0.0, 2.0)
    assert parse_axis("scenario.extra_time=[1]", cfg, hop).name == "extra_time"
    ax = parse_axis("scenario=[paper-sim, windy]", cfg, hop)
    assert ax == Axis("scenario", ("paper-sim", "windy")) and ax.name == "scenario"
    assert parse_axis("config=[neo]", cfg, hop).values == ("neo",)


@pytest.mark.parametrize("text,words", [
    ("wind.mean", ["KEY=[v1"]),
    ("nosuch=[1]", ["nosuch", "unknown key", "wind", "tracker"]),
    ("t_f=[0]", ["grid axis t_f = 0", "[0.01, 50] s"]),
    ("t_f=3", ["non-empty YAML list"]),
    ("method=[ibvs]", ["ibvs", "ovs, pbvs"]),
    ("replan_hz=[50]", ["replan_hz", "[0, 20]"]),
    ("wind.gust_std=[1, 1]", ["repeated"]),
    ("scenario=[paper-sim, no-such]", ["no such file", "windy"]),
    ("config=[3]", ["config", "name or file"]),
])
def test_bad_axes_are_config_errors(cfg, hop, text, words):
    with pytest.raises(ConfigError) as e:
        parse_axis(text, cfg, hop)
    for w in words:
        assert w in str(e.value)


def test_grid_points_are_what_the_loaders_build(cfg, hop, hop_dict):
    axes = [parse_axis("wind.mean=[[0,-2,0]]", cfg, hop),
            parse_axis("wind.gust_std=[0, 1]", cfg, hop),
            parse_axis("tracker.Q.0=[40]", cfg, hop)]
    pts = grid(axes)
    assert len(pts) == 2 and pts[1]["scenario.wind.gust_std"] == 1
    c, s = point_setup(cfg, hop, pts[1])
    sd = hop_dict(extra_time=0.5, t_f_values=[2.0], trials=1)
    sd["wind"].update(mean=[0, -2, 0], gust_std=1)
    cd = config_dict()
    cd["tracker"]["Q"][0] = 40
    assert s.hash() == from_dict(sd).hash() and c.hash() == config_from(cd).hash()
    assert c.hash() != cfg.hash() and hop.wind.gust_std == 0.0      # the bases are untouched
    with pytest.raises(ConfigError, match=r"grid point .*tracker.N.*\[1, 500\]"):
        point_setup(cfg, hop, {"config.tracker.N": 0})
    with pytest.raises(ConfigError, match="not an index"):
        point_setup(cfg, hop, {"config.tracker.Q.9": 1.0})
    # a whole scenario swapped in, a value set on it
    c, s = point_setup(cfg, hop, {"scenario": "windy", "scenario.wind.gust_std": 0.0})
    sd = default_dict("windy")
    sd["wind"]["gust_std"] = 0.0
    assert s.hash() == from_dict(sd).hash() and c is cfg
    with pytest.raises(ConfigError, match="given twice"):
        grid([axes[0], axes[0]])


def _independent_pixels(cfg, x, P, p_i):
    cam = Camera.from_config(cfg)
    return np.array([np.linalg.norm(cam.project(xi, P) - p_i) for xi in x])


@pytest.mark.compiler
@pytest.mark.slow
def test_sweep_flights_equal_single_flights(cfg, neo_build, hop, tmp_path):
    axes = [parse_axis("wind.mean=[[0,0,0],[0,-2,0]]", cfg, hop),
            parse_axis("t_f=[2.0, 2.5]", cfg, hop), parse_axis("method=[ovs]", cfg, hop)]
    res = run_sweep(cfg, hop, axes, trials=1, seed=5, jobs=1, progress=False, lib=neo_build)
    rows = res["rows"]
    assert res["flights"] == 4 and res["failed"] == 0 and len(rows) == 4
    assert [(r["wind.mean"], r["t_f"]) for r in rows] == [
        ("[0, 0, 0]", 2.0), ("[0, 0, 0]", 2.5), ("[0, -2, 0]", 2.0), ("[0, -2, 0]", 2.5)]
    tr, _ = load_controllers(cfg, neo_build)
    p_i = Camera.from_config(cfg).pixel_of_view(hop.desired_view)
    for r, pt in zip(rows, grid(axes)):
        _, s = point_setup(cfg, hop, pt)
        f = fly(cfg, s, "ovs", r["t_f"], seed=5, tracker=tr)
        for k in ("avg_px", "max_px", "final_pos_err", "rms_thrust", "tracker_failures"):
            assert r[k] == f.metrics[k], k
        e = _independent_pixels(cfg, f.x_true, hop.target_world, p_i)
        hover = f.t > r["t_f"] + 1e-9
        assert r["hover_avg_px"] == pytest.approx(e[hover].mean(), rel=1e-9)
        assert r["hover_final_px"] == pytest.approx(e[-1], rel=1e-9)
        win = ~hover
        xp = np.array([f.plan.sample(t)[0] for t in f.t[win]])
        ep = _independent_pixels(cfg, xp, f.target_detected, p_i)
        assert r["plan_avg_px"] == pytest.approx(ep.mean(), rel=1e-9)
        assert r["plan_max_px"] == pytest.approx(ep.max(), rel=1e-9)
    # headwind: the vehicle pitches into it and the camera with it
    assert rows[2]["hover_final_px"] > rows[0]["hover_final_px"] + 5.0
    # the tidy table: one row per flight, floats exact
    path = write_csv(rows, tmp_path / "sweep.csv")
    back = list(csv.DictReader(path.open()))
    assert len(back) == 4 and float(back[3]["avg_px"]) == rows[3]["avg_px"]
    assert json.loads(back[2]["wind.mean"]) == [0, -2, 0] and back[0]["status"] == "ok"
    text = format_summary(rows, axes)
    assert text.count("\n") == 5 and "hover px" in text
    fig = sweep_figure(rows, axes, tmp_path / "sweep.png")
    assert fig.stat().st_size > 10000


def test_sweep_cli_errors_exit_2(tmp_path):
    def cli(*a):
        return subprocess.run([sys.executable, "-m", "tavn_gen.cli", "sweep", *a],
                              capture_output=True, text=True)
    for args, word in ((("--grid", "nosuch=[1]"), "nosuch"), ((), "--grid"),
                       (("--grid", "tracker.N=[0]"), "tracker.N")):
        r = cli(*args)
        assert r.returncode == 2, r.stderr
        assert len(r.stderr.strip().splitlines()) == 1 and word in r.stderr


@pytest.mark.compiler
@pytest.mark.slow
def test_sweep_cli_end_to_end(neo_build, tmp_path, hop_dict):
    import yaml
    d = hop_dict(extra_time=0.5, t_f_values=[2.0], trials=1)
    sc = tmp_path / "hop.yaml"
    sc.write_text(yaml.safe_dump(d))
    r = subprocess.run([sys.executable, "-m", "tavn_gen.cli", "sweep", str(sc), "--lib",
                        str(neo_build), "--grid", "wind.gust_std=[0, 0.5]", "--grid",
                        "method=[ovs]", "--jobs", "1", "--out", str(tmp_path / "out")],
                       capture_output=True, text=True, cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert "Sweep hop: 2 flights" in r.stdout and "2/2 flights" in r.stderr
    rows = list(csv.DictReader((tmp_path / "out" / "sweep.csv").open()))
    assert [(x["wind.gust_std"], x["method"], x["status"]) for x in rows] == \
        [("0", "ovs", "ok"), ("0.5", "ovs", "ok")]
    assert (tmp_path / "out" / "sweep.png").stat().st_size > 10000
