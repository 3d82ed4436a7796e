"""Checks of a planner solution against independent references, shared by the planner
tests: dynamics re-simulated with the NumPy RK4 (tavn_gen.reference), x_0, x_N and the
input box."""
import numpy as np

from tavn_gen import reference
from tavn_gen.rotations import wrap_angle


def assert_feasible_plan(cfg, sol, x0, xg, h, f_ext=None):
    """RK4 defects <= 1e-8, x_0 = x0, x_N at the goal (yaw unwrapped near x0) to 1e-6,
    inputs inside the box; returns that unwrapped goal."""
    N = cfg.planner.N
    fe = np.zeros(3) if f_ext is None else np.asarray(f_ext, float)
    defects = [np.abs(reference.rk4(cfg, sol.x[k], sol.u[k], fe, h,
                                    cfg.planner.rk4_substeps) - sol.x[k + 1]).max()
               for k in range(N)]
    assert max(defects) <= 1e-8
    xg_u = np.array(xg, float)
    xg_u[5] = x0[5] + wrap_angle(xg[5] - x0[5])
    assert np.abs(sol.x[N] - xg_u).max() <= 1e-6
    assert np.all(sol.x[0] == x0)
    assert np.all(sol.u >= cfg.u_min) and np.all(sol.u <= cfg.u_max)
    return xg_u
