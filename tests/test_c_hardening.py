"""The C library's hardening checks (tests/c/hardening.c) built against the generated code.

Each check of the driver was a hole (issue 13): a tiny t_f stored a non-finite plan, a
NULL target left the previous plan and its warm flag, the observer's codes collided with
the library's and it accepted garbage bytes, set_guess clamped where the tracker refused,
corrupted counts behind an intact magic reached undefined behaviour.  The same driver
runs under AddressSanitizer/UBSan in ``make sanitize``.
"""
import shutil
import subprocess
from pathlib import Path

import pytest

pytestmark = pytest.mark.compiler

HERE = Path(__file__).resolve().parent / "c"
CHECKS = ("tiny_and_long_tf", "long_tf_solved", "clamp_nan", "null_target",
          "set_guess_consistent", "observer_codes", "corrupted_structs", "closed_loop")


@pytest.fixture(scope="module")
def driver(neo_build, tmp_path_factory):
    cc = shutil.which("gcc") or shutil.which("cc")
    exe = tmp_path_factory.mktemp("hardening") / "hardening"
    srcs = sorted(str(p) for p in Path(neo_build).glob("*.c"))
    cmd = [cc, "-std=c99", "-O2", "-Wall", "-Wextra", "-Wpedantic", "-Werror",
           "-Wno-unused-const-variable", f"-I{neo_build}", f"-I{HERE}",
           str(HERE / "hardening.c"), *srcs, "-lm", "-o", str(exe)]
    r = subprocess.run(cmd, capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    return exe


@pytest.mark.parametrize("name", CHECKS)
def test_c_hardening_check(driver, name):
    r = subprocess.run([str(driver), name], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr + r.stdout
    assert f"hardening: {name} passed" in r.stdout


def test_observer_codes_through_python(neo_build):
    """The observer's codes as the host sees them: its own range, each with a string."""
    from tavn_gen.binding import Library
    L = Library(neo_build)
    for s in (101, -101, -102, -103, -104, -106, -107):
        assert "observer" in L.status_string(s), s
    assert "observer" not in L.status_string(1)
