"""Disturbance observer: C (compiled standalone) vs the NumPy reference, convergence, errors."""
import ctypes

import numpy as np
import pytest

from tavn_gen import reference
from tavn_gen.observer import (CObserver, ObserverError, ReferenceObserver, compile_standalone,
                               observer_params)

pytestmark = pytest.mark.compiler


@pytest.fixture(scope="module")
def libpath(tmp_path_factory):
    # Compiling the C file on its own also proves it is standalone (no other sources needed).
    return compile_standalone(tmp_path_factory.mktemp("obs"))


def _random_params(rng, cfg):
    return observer_params(cfg, dt=rng.uniform(0.005, 0.05), drag_kd=rng.uniform(0.0, 0.05),
                           q_vel=rng.uniform(0.05, 1.0), q_force=rng.uniform(0.1, 3.0),
                           r_pos=rng.uniform(0.005, 0.1), r_vel=rng.uniform(0.01, 0.2),
                           init_std_force=rng.uniform(0.3, 3.0), f_max=rng.uniform(1.0, 6.0))


def test_c_matches_numpy_reference(cfg, rng, libpath):
    for trial in range(5):
        params = _random_params(rng, cfg)
        c, ref = CObserver(libpath, params), ReferenceObserver(params)
        x = np.r_[rng.uniform(-10, 10, 3), rng.uniform(-0.3, 0.3, 2), rng.uniform(-3, 3), rng.normal(0, 1, 3)]
        c.reset(x)
        ref.reset(x)
        clamps = 0
        for k in range(400):
            u = np.r_[rng.uniform(-0.4, 0.4, 2), rng.uniform(-1.5, 1.5), rng.uniform(5, 20)]
            c.predict(u)
            ref.predict(u)
            # measurements that wander and jump, so that the clamp is exercised too
            x = x + np.r_[rng.normal(0, 0.05, 3), rng.normal(0, 0.02, 3), rng.normal(0, 0.05, 3)]
            if k % 97 == 50:
                x[6:9] += rng.normal(0, 2.0, 3)
            c.update(x)
            ref.update(x)
            clamps += ref.clamped
            z, P = c.state()
            np.testing.assert_allclose(z, ref.z, rtol=0, atol=1e-12)
            np.testing.assert_allclose(P, ref.P, rtol=0, atol=1e-12)
            np.testing.assert_allclose(c.force, ref.force, rtol=0, atol=1e-12)
        assert np.linalg.norm(ref.force) <= params["f_max"] * (1 + 1e-12)
        assert clamps > 0, "the random sequence should have hit the |f_ext| clamp"


def test_converges_to_constant_force(cfg):
    """On the controller model itself (RK4 truth, sensor noise), d → f_true within 2 s."""
    params = observer_params(cfg)
    obs = ReferenceObserver(params)
    noise = np.random.default_rng(7)
    f_true = np.array([0.8, -0.5, 0.3])
    m = cfg.model
    u = np.array([0.05, -0.04, 0.2, 9.9])
    # start at the attitude the first-order model holds for this command, moving
    x = np.array([1.0, 2.0, 5.0, m.k_roll * u[0], m.k_pitch * u[1], 0.3, 1.0, -0.5, 0.2])
    std = np.r_[np.full(3, params["r_pos"]), np.zeros(3), np.full(3, params["r_vel"])]
    obs.reset(x + noise.normal(0, 1, 9) * std)
    dt = params["dt"]
    est = []
    for k in range(int(4.0 / dt)):
        obs.predict(u)
        x = reference.rk4(cfg, x, u, f_true, dt, 4)
        obs.update(x + noise.normal(0, 1, 9) * std)
        est.append(obs.force)
    est = np.array(est)
    errs = np.linalg.norm(est - f_true, axis=1)
    t = dt * (1 + np.arange(len(errs)))
    assert errs[0] > 0.5  # it did start far away
    # stated convergence time: from 1 s on the error stays inside the noise band 0.2 m/s²,
    # and the mean estimate over [2, 4] s is unbiased to 0.03 m/s² per axis
    assert errs[t >= 1.0].max() < 0.2
    np.testing.assert_allclose(est[t >= 2.0].mean(axis=0), f_true, atol=0.03)


def test_nonfinite_input_rejected_state_unchanged(cfg, libpath):
    c = CObserver(libpath, observer_params(cfg))
    x = np.array([1.0, 2.0, 3.0, 0.01, -0.02, 0.5, 0.1, 0.2, -0.1])
    c.reset(x)
    c.predict([0, 0, 0, 9.81])
    c.update(x)
    before = c.raw_bytes()
    z0, P0 = c.state()
    for bad in (np.nan, np.inf, -np.inf):
        for i in range(9):
            y = x.copy()
            y[i] = bad
            assert c.update(y, raise_on_error=False) == -102
            assert c.raw_bytes() == before
        u = np.array([0, 0, 0, 9.81])
        u[3] = bad
        assert c.predict(u, raise_on_error=False) == -102
        assert c.raw_bytes() == before
    z1, P1 = c.state()
    assert np.array_equal(z0, z1) and np.array_equal(P0, P1)
    assert "non-finite" in c.status_string(-102)
    with pytest.raises(ObserverError, match="status -102"):
        c.update(np.full(9, np.nan))


def test_clamp_holds_for_a_tiny_f_max(cfg, libpath):
    """|f_ext| <= f_max also where the force's squares underflow (f_max = 1e-160, found by
    the fuzzer: a plain sum of squares left |f| 2e-4 above it); the norm here is
    math.hypot, which does not underflow.  A subnormal f_max is refused (status -103)."""
    import math
    params = observer_params(cfg, f_max=1e-160)
    c = CObserver(libpath, params)
    x = np.r_[8.0, -12.0, 14.0, 0.0, 0.0, 1.918, 0.0, 0.0, 0.0]
    c.reset(x)
    for k in range(50):
        c.predict([0.0, 0.0, 0.0, 9.81])
        x = x + np.r_[0.0, 0.0, 0.0, 0.3, -0.2, 0.1, 0.0, 0.0, 0.0]
        c.update(x)
        f = np.asarray(c.force, dtype=float)
        assert math.hypot(*f) <= 1e-160 * (1 + 1e-12), (k, f)
    assert math.hypot(*f) > 0.5e-160    # the clamp was active
    with pytest.raises(ObserverError, match="status -103"):
        CObserver(libpath, observer_params(cfg, f_max=1e-310))

def test_api_errors(cfg, libpath):
    lib = ctypes.CDLL(str(libpath))
    lib.tavn_observer_update.argtypes = [ctypes.c_void_p, ctypes.c_void_p]
    assert lib.tavn_observer_update(None, None) == -101
    for key, bad in (("dt", 0.0), ("r_pos", 0.0), ("q_force", -1.0), ("f_max", np.nan)):
        with pytest.raises(ObserverError, match="status -103"):
            CObserver(libpath, observer_params(cfg, **{key: bad}))
    c = CObserver(libpath, observer_params(cfg))
    with pytest.raises(ObserverError, match="status -104"):
        c.predict([0, 0, 0, 9.81])  # before reset
    names = {c.status_string(s) for s in (0, -101, -102, -103, -104, -106, -107, 101)}
    assert len(names) == 8 and "unknown" in c.status_string(99)
    assert "unknown" in c.status_string(1)      # 1-5 are the tracker's/planner's codes


@pytest.mark.compiler
def test_generated_default_params_match_config(cfg, neo_build, tmp_path):
    """tavn_observer_params.h carries the config's observer parameters, in field order."""
    import subprocess
    src = tmp_path / "p.c"
    src.write_text('#include <stdio.h>\n#include "tavn_observer_params.h"\nint main(void) {\n'
                   '    const tavn_observer_params *p = &tavn_observer_default_params;\n'
                   '    tavn_observer o;\n    if (tavn_observer_init(&o, p)) return 1;\n'
                   '    printf("%.17g %.17g %.17g %.17g %.17g %.17g %.17g %.17g %.17g %.17g %.17g\\n",'
                   ' p->dt, p->g, p->drag_kd, p->q_vel, p->q_force, p->r_pos, p->r_vel,'
                   ' p->init_std_pos, p->init_std_vel, p->init_std_force, p->f_max);\n'
                   '    return 0;\n}\n')
    exe = tmp_path / "p"
    subprocess.run(["gcc", "-std=c99", "-Wall", "-Wextra", "-Wpedantic", "-Werror",
                    "-I", str(neo_build), str(src), str(neo_build / "libtavn.a"), "-lm",
                    "-o", str(exe)], check=True)
    out = [float(v) for v in subprocess.run([str(exe)], capture_output=True, text=True,
                                            check=True).stdout.split()]
    assert out == list(observer_params(cfg).values())
