"""Cross build for aarch64 and run under qemu: the generated C gives the host's answers."""
import shutil
import subprocess

import numpy as np
import pytest

from tavn_gen import codegen

pytestmark = [pytest.mark.compiler,
              pytest.mark.skipif(shutil.which("aarch64-linux-gnu-gcc") is None
                                 or shutil.which("qemu-aarch64") is None,
                                 reason="needs gcc-aarch64-linux-gnu and qemu-user")]

DRIVER = r"""
#include <stdio.h>
#include "tavn_tracker.h"
#include "tavn_planner.h"
static tavn_tracker T;
static tavn_planner P;
int main(void)
{
    double x0[9] = {0, 0, 2, 0, 0, 0, 0, 0, 0}, xr[9] = {2, -1, 3, 0, 0, 0.5, 0, 0, 0};
    double ur[4] = {0, 0, 0, 9.81}, u[4], x[9];
    double s0[9] = {8, -12, 14, 0, 0, 1.918, 0, 0, 0}, g[9] = {6, 2, 9.4, 0, 0, 1.57, 0, 0, 0};
    double tag[3] = {5.948112675780602, 5.908813041766038, 7.971919426697325};
    int k, i, s, it;
    double kkt, obj;
    tavn_tracker_init(&T);
    for (k = 0; k <= TAVN_TRACKER_N; ++k) tavn_tracker_set_reference(&T, k, xr, ur);
    for (i = 0; i < 5; ++i) {
        s = tavn_tracker_step(&T, x0, u);
        printf("tracker %d %.17g %.17g %.17g %.17g\n", s, u[0], u[1], u[2], u[3]);
    }
    tavn_planner_init(&P);
    s = tavn_planner_solve(&P, s0, g, tag, 6.6);
    tavn_planner_stats(&P, &it, &kkt, &obj, 0, 0);
    tavn_planner_get_solution(&P, TAVN_PLANNER_N / 2, x, u);
    printf("planner %d %d %.17g", s, it, obj);
    for (i = 0; i < 9; ++i) printf(" %.17g", x[i]);
    printf("\n");
    return 0;
}
"""


def _run(cmd, **kw):
    return subprocess.run(cmd, check=True, capture_output=True, text=True, **kw).stdout


def _parse(out):
    rows = [line.split() for line in out.strip().splitlines()]
    return [(r[0], int(r[1]), np.array([float(v) for v in r[2:]])) for r in rows]


def test_aarch64_build_runs_and_matches_host(tmp_path, cfg):
    host, cross = tmp_path / "host", tmp_path / "cross"
    for d, cc, ar in ((host, "gcc", "ar"), (cross, "aarch64-linux-gnu-gcc", "aarch64-linux-gnu-ar")):
        codegen.generate(cfg, d)
        _run(["make", "-C", str(d), "-j2", "static", f"CC={cc}", f"AR={ar}"])
        (d / "driver.c").write_text(DRIVER)
        _run([cc, "-std=c99", "-O2", "-I", str(d), str(d / "driver.c"), str(d / "libtavn.a"),
              "-lm", "-o", str(d / "driver")])
    assert "aarch64" in _run(["file", str(cross / "driver")])
    a = _parse(_run([str(host / "driver")]))
    b = _parse(_run(["qemu-aarch64", "-L", "/usr/aarch64-linux-gnu", str(cross / "driver")]))
    assert [r[:2] for r in a] == [r[:2] for r in b]          # same statuses (and iterations)
    assert all(r[1] == 0 for r in a[:5]) and a[5][1] == 0
    for (_, _, va), (_, _, vb) in zip(a, b):
        # same algorithm, different FMA contraction: agreement to rounding, not bits
        assert np.allclose(va, vb, rtol=1e-9, atol=1e-9)
