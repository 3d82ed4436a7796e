"""tavn_runner cross-built for aarch64 (make -C firmware_host CC=aarch64-linux-gnu-gcc) and
flown in lockstep under qemu: the same flight as the host's runner."""
import shutil
import subprocess

import pytest

from tavn_gen import sil
from tavn_gen.scenario import load_scenario

pytestmark = [pytest.mark.compiler,
              pytest.mark.skipif(shutil.which("aarch64-linux-gnu-gcc") is None
                                 or shutil.which("qemu-aarch64") is None
                                 or shutil.which("make") is None,
                                 reason="needs gcc-aarch64-linux-gnu, qemu-user and make")]

QEMU = ["qemu-aarch64", "-L", "/usr/aarch64-linux-gnu"]
STRICT = "-std=c99 -O2 -fno-math-errno -Wall -Wextra -Wpedantic -Werror"


def test_aarch64_runner_flies_like_the_host_runner(neo_build, runner_exe, tmp_path, cfg):
    exe = sil.build_runner(neo_build, tmp_path / "aarch64", cc="aarch64-linux-gnu-gcc",
                           cflags=STRICT)
    assert "aarch64" in subprocess.run(["file", str(exe)], capture_output=True, text=True).stdout
    help_text = subprocess.run([*QEMU, str(exe), "--help"], capture_output=True, text=True,
                               check=True).stdout
    assert "--autopilot px4|ardupilot" in help_text
    host = runner_exe
    sc = load_scenario("paper-sim")
    a = sil.fly_process(cfg, sc, "pbvs", 5.1, seed=2, exe=host)
    b = sil.fly_process(cfg, sc, "pbvs", 5.1, seed=2, exe=exe, prefix=QEMU)
    assert b.metrics["final_pos_err"] < 0.2 and b.metrics["runner"]["missions"] == 1
    for k in ("avg_px", "max_px", "rms_thrust", "final_pos_err"):
        # the same C on another architecture: rounding (FMA contraction), not behaviour
        assert abs(b.metrics[k] - a.metrics[k]) <= 1e-3 * max(abs(a.metrics[k]), 1e-3), k
