"""The CLI's contract: every subcommand listed, bad arguments are one-line errors with exit 2."""
import subprocess
import sys

import pytest

COMMANDS = ("config", "identify", "build", "plan", "fly", "experiment", "bench", "sweep")


def _cli(*args):
    return subprocess.run([sys.executable, "-m", "tavn_gen.cli", *args], capture_output=True,
                          text=True)


def test_help_lists_every_subcommand():
    r = _cli("--help")
    assert r.returncode == 0
    for c in COMMANDS:
        assert f"\n    {c}" in r.stdout, c


@pytest.mark.parametrize("args,words", [
    (("bench", "tracker", "--N", "0"), ["--N", "[1, 500]"]),
    (("bench", "planner", "--steps", "0"), ["--steps"]),
    (("bench", "planner", "--random", "-1"), ["--random", "[0, 10000]"]),
    (("bench", "planner", "--solves", "0"), ["--solves", "[1, 10000]"]),
    (("bench", "planner", "--repeat", "0"), ["--repeat", "[1, 100]"]),
    (("bench", "tracker", "--constraints", "z_min"), ["--constraints", "KEY=VALUE"]),
    (("bench", "tracker", "--constraints", "v_max=-1"), ["constraints.v_max"]),
    (("bench", "plant", "--constraints", "z_min=1"), ["--constraints", "bench planner"]),
    (("plan", "--tf", "-1", "--out", "/tmp/x.json"), ["--tf", "[0.01, 50]"]),
    (("bench", "planner", "--constraints", "z_min=8,zmax"), ["--constraints", "KEY=VALUE"]),
    (("bench", "planner", "--constraints", "z_max=high"), ["z_max", "not a number"]),
    (("bench", "planner", "--constraints", "z_top=1"), ["constraints.z_top", "unknown key"]),
    (("bench", "planner", "--constraints", "z_min=9,z_max=8"), ["z_min", "< constraints.z_max"]),
    (("bench", "planner", "--constraints", "v_max=0"), ["constraints.v_max", "(0, 1000]"]),
    (("experiment", "no-such-scenario"), ["no such file", "paper-sim"]),
    (("build", "--config", "/no/such.yaml"), ["no such file"]),
    (("experiment", "--scheduler", "local:0"), ["local:N", "256"]),
    (("experiment", "--retries", "-1"), ["retries", "[0, 100]"]),
    (("sweep", "--grid", "t_f=[-1]"), ["grid axis t_f = -1", "[0.01, 50] s"]),
])
def test_bad_arguments_exit_2_in_one_line(args, words):
    r = _cli(*args)
    assert r.returncode == 2, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1
    for w in words:
        assert w in lines[0]


def test_non_mapping_yaml_is_a_short_error(tmp_path):
    f = tmp_path / "list.yaml"
    f.write_text("- a\n- b\n" * 200)
    r = _cli("config", "show", "--config", str(f))
    assert r.returncode == 2
    assert "expected a mapping" in r.stderr and len(r.stderr) < 300


def test_experiment_and_sweep_share_the_cluster_options():
    """One declaration (commands/args.py): the same flags, defaults, choices and help text."""
    import argparse
    from tavn_gen.cli import build_parser
    sub = next(a for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction))
    shared = ("scenario", "config", "scheduler", "retries", "worker_lib")

    def block(name):
        acts = {a.dest: a for a in sub.choices[name]._actions}
        return [(d, acts[d].option_strings, acts[d].default, acts[d].choices, acts[d].help)
                for d in shared]
    assert block("experiment") == block("sweep")
    assert block("sweep")[4] == (
        "worker_lib", ["--worker-lib"], "ship", ("ship", "build"),
        "with --scheduler: ship the generated sources to the workers (compiled there) or let "
        "each worker generate them from the config")
    assert block("sweep")[3] == ("retries", ["--retries"], 1, None,
                                 "with --scheduler: retries of a flight that raised (default 1)")
    for name in ("experiment", "sweep"):
        r = _cli(name, "--help")
        assert r.returncode == 0
        assert "[--scheduler ADDRESS]" in r.stdout and "--worker-lib {ship,build}" in r.stdout
