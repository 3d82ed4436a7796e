"""Bad input to the loaders and the CLI: one line naming the field or option, exit 2, fast.

Each case here was a hole (issue 13): a duplicate key silently won, an alias bomb ran for
minutes, deep nesting raised RecursionError, bad options gave tracebacks or exit 0/1.
"""
import os
import subprocess
import sys
import time

import pytest
import yaml

from tavn_gen import config as config_mod
from tavn_gen.config import ConfigError, load_config
from tavn_gen.scenario import load_scenario

NEO = os.path.join(os.path.dirname(config_mod.__file__), "configs", "neo.yaml")
PAPER = os.path.join(os.path.dirname(config_mod.__file__), "scenarios", "paper-sim.yaml")


def _cli(*args, cwd=None, timeout=120):
    return subprocess.run([sys.executable, "-m", "tavn_gen.cli", *args], capture_output=True,
                          text=True, cwd=cwd, timeout=timeout)


def _one_line_exit_2(r, *words):
    assert r.returncode == 2, (r.returncode, r.stderr[-2000:])
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and len(lines[0]) < 400, r.stderr[:2000]
    for w in words:
        assert w in lines[0], (w, lines[0])
    return lines[0]


def _neo_text():
    with open(NEO) as f:
        return f.read()


def _paper_text():
    with open(PAPER) as f:
        return f.read()


# --- duplicate keys ---------------------------------------------------------------

def test_duplicate_config_key_is_refused(tmp_path):
    text = _neo_text()
    assert "tracker:\n  N: 20\n" in text
    f = tmp_path / "dup.yaml"
    f.write_text(text.replace("tracker:\n  N: 20\n", "tracker:\n  N: 20\n  N: 7\n", 1))
    with pytest.raises(ConfigError, match=r"tracker\.N: duplicate key"):
        load_config(f)
    # a plain yaml.safe_load keeps the last value: the loader, not PyYAML, refuses it
    assert yaml.safe_load(f.read_text())["tracker"]["N"] == 7


def test_duplicate_scenario_key_is_refused(tmp_path):
    text = _paper_text()
    f = tmp_path / "dup.yaml"
    f.write_text(text + "\nextra_time: 9.0\nextra_time: 1.0\n")
    with pytest.raises(ConfigError, match=r"extra_time: duplicate key"):
        load_scenario(f)
    g = tmp_path / "dup2.yaml"
    g.write_text(text.replace("target:\n", "target:\n  size: 2.0\n  size: 1.0\n", 1)
                 if "  size:" not in text else text.replace("  size:", "  size: 2.0\n  size:", 1))
    with pytest.raises(ConfigError, match=r"target\.size: duplicate key"):
        load_scenario(g)


# --- alias bombs, depth, size, long values in messages ------------------------------

def _bomb(levels=9, width=9):
    lines = ["l0: &l0 [" + ", ".join(["1.0"] * width) + "]"]
    for i in range(1, levels + 1):
        lines.append(f"l{i}: &l{i} [" + ", ".join([f"*l{i - 1}"] * width) + "]")
    return "\n".join(lines) + "\n", f"*l{levels}"


def test_alias_bomb_in_a_checked_field_is_refused_fast(tmp_path):
    defs, ref = _bomb()
    text = _neo_text().replace("tracker:\n  N: 20\n", f"tracker:\n  N: 20\n  Q: {ref}\n", 1)
    text = text.replace("\n  Q: [", "\n  Qold: [", 0)
    f = tmp_path / "bomb.yaml"
    f.write_text(defs + text)
    t0 = time.perf_counter()
    with pytest.raises(ConfigError, match="more than 100000 values") as e:
        load_config(f)
    assert time.perf_counter() - t0 < 10.0
    assert len(str(e.value)) < 300


def test_bomb_below_the_node_cap_gives_a_short_message():
    # 9^4 = 6561 shared leaves (l0 has 9) pass the node cap; the message must not repr them all
    defs, ref = _bomb(levels=3)
    data = config_mod.parse_yaml(defs + f"v: {ref}\n", "config", "<test>")
    md = dict(lo=0.0, hi=1.0, lo_open=False, hi_open=False, length=9)
    with pytest.raises(ConfigError) as e:
        config_mod._check_list("tracker.Q", data["v"], md)
    assert "tracker.Q" in str(e.value) and len(str(e.value)) <= 200


def test_recursive_alias_is_refused():
    with pytest.raises(ConfigError, match="recursive alias"):
        config_mod.parse_yaml("a: &a [1, *a]\n", "config", "<test>")


def test_deep_nesting_is_one_line_exit_2(tmp_path):
    f = tmp_path / "deep.yaml"
    f.write_text("[" * 100_000 + "]" * 100_000)
    r = _cli("config", "show", "--config", str(f))
    _one_line_exit_2(r, "nested deeper than 32 levels")
    g = tmp_path / "deep_block.yaml"
    g.write_text("".join("  " * i + f"k{i}:\n" for i in range(200)) + "  " * 200 + "v: 1\n")
    with pytest.raises(ConfigError, match="nested deeper"):
        load_config(g)


def test_long_list_gives_a_short_message(tmp_path):
    text = _neo_text()
    i = text.index("  Q: [", text.index("tracker:"))
    f = tmp_path / "long.yaml"
    f.write_text(text[:i] + "  Q: [" + "1.0, " * 50_000 + text[i + len("  Q: ["):])
    with pytest.raises(ConfigError, match=r"tracker\.Q: expected a list of 9 numbers") as e:
        load_config(f)
    assert len(str(e.value)) < 300


def test_huge_file_is_refused_before_parsing(tmp_path):
    f = tmp_path / "huge.yaml"
    f.write_text("# " + "x" * config_mod.YAML_MAX_BYTES + "\n")
    with pytest.raises(ConfigError, match="allowed at most 1000000"):
        load_config(f)


# --- files that cannot be read as UTF-8 ----------------------------------------------

def test_non_utf8_file_is_one_line_exit_2(tmp_path):
    f = tmp_path / "latin1.yaml"
    f.write_bytes(_neo_text().encode().replace(b"name: neo", b"name: n\xe9o"))   # latin-1 é
    _one_line_exit_2(_cli("config", "show", "--config", str(f)), "not UTF-8", "latin1.yaml")
    _one_line_exit_2(_cli("fly", "--scenario", str(f)), "not UTF-8")


def test_unreadable_file_is_a_config_error(tmp_path, monkeypatch):
    f = tmp_path / "locked.yaml"
    f.write_text(_neo_text())

    real = type(f).read_bytes

    def denied(self):
        if self == f:
            raise PermissionError(13, "Permission denied")
        return real(self)
    monkeypatch.setattr(type(f), "read_bytes", denied)   # root reads any mode: patch instead
    with pytest.raises(ConfigError, match="cannot read .Permission denied"):
        load_config(f)
    from tavn_gen.cli import main
    assert main(["config", "show", "--config", str(f)]) == 2


# --- CLI options -----------------------------------------------------------------------

@pytest.mark.parametrize("args,words", [
    (("fly", "--tf", "nan"), ["--tf", "[0.01, 50] s"]),
    (("fly", "--tf", "-1"), ["--tf", "-1.0"]),
    (("fly", "--tf", "1e9"), ["--tf", "1000000000.0"]),
    (("fly", "--seed", "-1"), ["--seed", "-1", "[0, 9223372036854775807]"]),
    (("experiment", "--trials", "0"), ["--trials = 0", "[1, 100000]"]),
    (("experiment", "--jobs", "0"), ["--jobs = 0", "[1, 1024]"]),
    (("experiment", "--tf", "nan"), ["--tf", "nan"]),
    (("experiment", "--tf", "5", "1e-300"), ["--tf", "1e-300"]),
    (("experiment", "--seed", "-1"), ["--seed"]),
    (("plan", "--tf", "1e-300", "--method", "pbvs", "--out", "x.json"), ["--tf", "1e-300"]),
    (("plan", "--tf", "60", "--out", "x.json"), ["--tf", "[0.01, 50] s"]),
    (("plan", "--tf", "5", "--seed", "-1", "--out", "x.json"), ["--seed"]),
    (("bench", "planner", "--long"), ["--long", "bench tracker"]),
])
def test_bad_options_exit_2_in_one_line(tmp_path, args, words):
    _one_line_exit_2(_cli(*args, cwd=tmp_path), *words)
    assert not (tmp_path / "x.json").exists()


def test_out_pointing_at_the_wrong_kind_of_path(tmp_path):
    d = tmp_path / "adir"
    d.mkdir()
    f = tmp_path / "afile"
    f.write_text("keep\n")
    _one_line_exit_2(_cli("plan", "--tf", "5", "--method", "pbvs", "--out", str(d)),
                     "--out", "is a directory")
    _one_line_exit_2(_cli("experiment", "--out", str(f)), "--out", "is a file")
    _one_line_exit_2(_cli("experiment", "--out", str(f / "sub")), "--out", "is a file")
    _one_line_exit_2(_cli("build", "--out", str(f)), "--out", "is a file")
    _one_line_exit_2(_cli("fly", "--json", str(d)), "--json", "is a directory")
    _one_line_exit_2(_cli("fly", "--plot", str(f)), "--plot", "is a file")
    assert f.read_text() == "keep\n"


def test_identify_write_to_a_directory_fails_before_flying(tmp_path):
    t0 = time.perf_counter()
    r = _cli("identify", "--write", str(tmp_path))
    _one_line_exit_2(r, "--write", "is a directory")
    assert "flying" not in r.stderr
    assert time.perf_counter() - t0 < 30.0
    _one_line_exit_2(_cli("identify", "--write", str(tmp_path / "no" / "x.yaml")),
                     "--write", "does not exist")


@pytest.mark.compiler
def test_start_at_the_target_is_refused_not_solved_by_ipopt(neo_build, tmp_path):
    d = yaml.safe_load(_paper_text())
    P = d["target"]["position"]
    d.update(name="at-target", start=[P[0], P[1], P[2], 0.0, 0.0, d["start"][5], 0, 0, 0])
    sc = tmp_path / "at_target.yaml"
    sc.write_text(yaml.safe_dump(d))
    out = tmp_path / "plan.json"
    r = _cli("plan", "--tf", "5", "--scenario", str(sc), "--out", str(out), cwd=tmp_path)
    line = _one_line_exit_2(r, "x0", "from the camera", "at the target")
    assert "IPOPT" not in line and not out.exists()
    scen = load_scenario(sc)
    cfg = load_config()
    xg, Pw = scen.goal(cfg)
    # and the Python entry point refuses it for IPOPT alone too
    from tavn_gen.planner import ProblemRefused, solve_ovs_any
    from tavn_gen.binding import Library, Planner
    for planner in (None, Planner(Library(str(neo_build)))):    # IPOPT alone, and C first
        with pytest.raises(ProblemRefused):
            solve_ovs_any(cfg, scen.x0, xg, Pw, 5.0, planner)


# --- t_f: one range, one check, every entry ----------------------------------------------

BAD_TF = (0.0, 0.005, 50.5, 1000.0, -1.0, float("nan"), float("inf"), True, "5")
TF_ENTRIES = ("interpolate", "minimum_jerk", "fly", "fly_process", "run_experiment",
              "parse_axis", "scenario", "nominal_speed", "check_min_tf", "solve_ovs")


def _tf_entry(which):
    """(field named, call(t_f), which bad t_f it is asked about) of one Python entry."""
    import numpy as np
    from tavn_gen import experiment, feasibility, flight, initial_guess, pbvs, planner, sil, sweep
    from tavn_gen.scenario import default_dict, from_dict
    cfg = load_config()
    sc = load_scenario("paper-sim")
    xg, P = sc.goal(cfg)
    x0 = np.asarray(sc.x0, float)

    def every(tf):
        return True

    def scenario_values(tf):
        d = default_dict("paper-sim")
        d["t_f_values"] = [5.1, tf]
        return from_dict(d)
    return {
        "interpolate": ("t_f", lambda tf: pbvs.interpolate(x0, xg, tf, 55), every),
        "minimum_jerk": ("t_f", lambda tf: initial_guess.minimum_jerk(x0, xg, tf, 55), every),
        "fly": ("t_f", lambda tf: flight.fly(cfg, sc, "ovs", tf), every),
        "fly_process": ("t_f", lambda tf: sil.fly_process(cfg, sc, "ovs", tf), every),
        "run_experiment": ("t_f_values[1]", lambda tf: experiment.run_experiment(
            cfg, sc, t_f_values=[5.1, tf]), every),
        # YAML text: "5" is the number 5 there; true is tested below
        "parse_axis": ("grid axis t_f", lambda tf: sweep.parse_axis(
            f"t_f=[5.1, {tf!r}]", cfg, sc), lambda tf: isinstance(tf, float)),
        "scenario": ("t_f_values[1]", scenario_values, every),
        "nominal_speed": ("t_f", lambda tf: sc.nominal_speed(xg, tf), every),
        "check_min_tf": ("t_f", lambda tf: feasibility.check_min_tf(cfg, x0, xg, tf), every),
        "solve_ovs": ("t_f", lambda tf: planner.solve_ovs(cfg, x0, xg, P, tf), every),
    }[which]


@pytest.mark.parametrize("which", TF_ENTRIES)
def test_every_tf_entry_refuses_the_same_range_in_one_line(which):
    name, call, asks = _tf_entry(which)
    asked = [tf for tf in BAD_TF if asks(tf)]
    assert len(asked) >= 3
    for tf in asked:
        with pytest.raises(ValueError) as e:
            call(tf)
        msg = str(e.value)
        assert "\n" not in msg and len(msg) < 300, msg
        assert msg.startswith(f"{name} = ") and msg.endswith("allowed [0.01, 50] s"), (tf, msg)


def test_tf_check_allows_the_range_ends_and_numpy_numbers():
    import numpy as np
    from tavn_gen.config import PLANNER_TF_MAX, PLANNER_TF_MIN, check_tf
    assert (PLANNER_TF_MIN, PLANNER_TF_MAX) == (0.01, 50.0)
    assert check_tf(0.01) == 0.01 and check_tf(50) == 50.0 and type(check_tf(50)) is float
    assert check_tf(np.float64(6.6)) == 6.6 and check_tf(np.int64(5)) == 5.0
    with pytest.raises(ConfigError, match=r"^t_f = 60.0 is out of range; allowed \[0.01, 50\] s$"):
        check_tf(np.float64(60.0))
    from tavn_gen.sweep import parse_axis
    assert parse_axis("t_f=[0.01, 50]", load_config(), load_scenario("paper-sim")).values \
        == (0.01, 50.0)
    with pytest.raises(ConfigError, match=r"^grid axis t_f = True is out of range"):
        parse_axis("t_f=[true]", load_config(), load_scenario("paper-sim"))


@pytest.mark.parametrize("args,words", [
    (("sweep", "--grid", "t_f=[5.1, 60]"), ["grid axis t_f = 60", "[0.01, 50] s"]),
    (("fly", "--tf", "50.5"), ["--tf = 50.5", "[0.01, 50] s"]),
    (("experiment", "--tf", "0.005"), ["--tf = 0.005", "[0.01, 50] s"]),
])
def test_tf_options_exit_2_in_one_line(tmp_path, args, words):
    _one_line_exit_2(_cli(*args, cwd=tmp_path), *words)
