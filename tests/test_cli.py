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
    (("bench", "tracker", "--constraints", "z_min"), ["--constraints", "key=value"]),
    (("bench", "tracker", "--constraints", "v_max=-1"), ["constraints.v_max"]),
    (("bench", "planner", "--constraints", "z_min=1"), ["--constraints", "bench tracker"]),
    (("plan", "--tf", "-1", "--out", "/tmp/x.json"), ["--tf", "[0.01, 50]"]),
    (("experiment", "no-such-scenario"), ["no such file", "paper-sim"]),
    (("build", "--config", "/no/such.yaml"), ["no such file"]),
    (("experiment", "--scheduler", "local:0"), ["local:N", "256"]),
    (("experiment", "--retries", "-1"), ["retries", "[0, 100]"]),
    (("sweep", "--grid", "t_f=[-1]"), ["t_f", "(0, 1000]"]),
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
